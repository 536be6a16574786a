"""swarm adapters: gymnasium ids (check_env) and the PettingZoo ParallelEnv (parallel_api_test)."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

import swarm

IDS = [
    "swarm/Rendezvous-v0",
    "swarm/Dispersion-v0",
    "swarm/Pursuit-v0",
    "swarm/MultiPursuit-v0",
    "swarm/BoxClustering-v0",
]


def test_ids_are_registered_on_import():
    assert set(IDS) <= set(gymnasium.registry)
    assert set(swarm.GYM_IDS) == set(IDS)


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # check_env reports problems as warnings: none allowed
        check_env(gymnasium.make(env_id).unwrapped)


def test_import_swarm_does_not_import_adapters_or_matplotlib():
    code = (
        "import sys, swarm; bad = [m for m in ('swarm.gym_env', 'swarm.pettingzoo_env', 'pettingzoo', "
        "'matplotlib') if m in sys.modules]; assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_gym_observation_layout_homogeneous():
    env = gymnasium.make("swarm/Rendezvous-v0", num_agents=5, obs_velocity=True).unwrapped
    obs, info = env.reset(seed=0)
    assert isinstance(env.observation_space, spaces.Graph) and env.action_space.shape == (5, 2)
    assert obs.nodes.shape == (5, 3) and obs.edges.shape == (20, 3) and obs.edge_links.shape == (20, 2)
    batched = env.swarm_env.observe()
    np.testing.assert_array_equal(obs.edges, batched.edges.numpy())
    np.testing.assert_array_equal(obs.edge_links[:, 0], batched.senders.numpy())  # (sender, receiver)
    np.testing.assert_array_equal(obs.edge_links[:, 1], batched.receivers.numpy())
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert isinstance(reward, float) and "mean_pairwise_distance" in info and obs in env.observation_space


def test_gym_pursuit_flattening_and_episode_end():
    env = gymnasium.make("swarm/Pursuit-v0", num_agents=3, max_steps=4, culling="knn", k=1).unwrapped
    obs, _ = env.reset(seed=0)
    # agents 0..2, evader 3; one-hot type columns first
    assert obs.nodes.shape == (4, 3) and obs.nodes[:3, 0].tolist() == [1, 1, 1] and obs.nodes[3, :2].tolist() == [0, 1]
    aa, ea = obs.edges[:, 0] == 1, obs.edges[:, 1] == 1
    assert aa.sum() == 3 and ea.sum() == 3 and (obs.edge_links[ea, 0] == 3).all()
    assert (obs.edge_links[:, 1] < 3).all()  # only agents receive
    for _ in range(4):
        obs, r, term, trunc, info = env.step(np.zeros((3, 2), np.float32))
        if term or trunc:
            break
    assert trunc or term
    frame = gymnasium.make("swarm/Pursuit-v0", num_agents=3, render_mode="rgb_array").unwrapped
    frame.reset(seed=0)
    img = frame.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8


def test_gym_reset_options_start_circle_is_deterministic():
    env = gymnasium.make("swarm/Rendezvous-v0").unwrapped
    a, _ = env.reset(options={"start": "circle"})
    b, _ = env.reset(options={"start": "circle"})
    np.testing.assert_array_equal(a.edges, b.edges)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(task="rendezvous", num_agents=4, max_steps=6),
        dict(task="dispersion", num_agents=4, max_steps=6, culling="radius", radius=3.0),
        dict(task="pursuit", num_agents=3, max_steps=6, num_evaders=2, observation="global"),
        dict(task="pursuit", num_agents=3, max_steps=30, catch_radius=30.0),
    ],
)
def test_pettingzoo_parallel_api(kwargs):
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_api_test

    env = swarm.SwarmParallelEnv(**kwargs)
    parallel_api_test(env, num_cycles=40)
    a = env.possible_agents[0]
    assert env.observation_space(a) is env.observation_space(a) and env.action_space(a) is env.action_space(a)


def test_pettingzoo_local_view_is_the_in_neighbourhood():
    pytest.importorskip("pettingzoo")
    env = swarm.parallel_env(task="rendezvous", num_agents=5, culling="knn", k=2)
    obs, infos = env.reset(seed=1)
    batched = env.swarm_env.observe()
    for i, agent in enumerate(env.possible_agents):
        g = obs[agent]
        sel = (batched.receivers == i).numpy()
        assert g.nodes.shape == (3, 1) and g.edge_links.tolist() == [[1, 0], [2, 0]]
        np.testing.assert_array_equal(g.edges, batched.edges.numpy()[sel])
        assert g in env.observation_space(agent)
    actions = {a: env.action_space(a).sample() for a in env.agents}
    obs, rewards, term, trunc, infos = env.step(actions)
    assert len(set(rewards.values())) == 1  # shared reward


def test_pettingzoo_missing_gives_clear_error(monkeypatch):
    import swarm.pettingzoo_env as pz

    monkeypatch.setattr(pz, "_ParallelEnv", None)
    with pytest.raises(ImportError, match="pip install pettingzoo"):
        pz.SwarmParallelEnv()
