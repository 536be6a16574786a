"""swarm.render: rollout records an episode; PNG and GIF files are written atomically with the right frames."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

import swarm
from swarm import chase_policy, gather_policy, random_policy, spread_policy
from swarm.render import _torus_copies, animation_frames


def test_rollout_records_one_episode_with_end_state():
    env = swarm.make("rendezvous", num_envs=3, num_agents=4, max_steps=7)
    traj = swarm.rollout(env, random_policy(0), world=1, start="circle", seed=0)
    assert traj.positions.shape == (8, 4, 2) and traj.rewards.shape == (7,) and traj.task_positions == {}
    circle = swarm.circle_positions(4, 12.0, 6.0, torch.device("cpu"), torch.float32).numpy()
    np.testing.assert_allclose(traj.positions[0], circle)
    # the last entry is the end state of the episode, not the autoreset start
    assert not np.allclose(traj.positions[-1], circle)
    steps = np.abs(np.diff(traj.positions, axis=0))
    steps = np.minimum(steps, 12.0 - steps)
    assert steps.max() <= env.max_speed + 1e-5


def test_rollout_pursuit_stops_at_catch():
    env = swarm.make("pursuit", num_envs=2, num_agents=6, evader_policy="linear", catch_radius=8.0)
    traj = swarm.rollout(env, chase_policy(), start="random", seed=3)
    assert traj.terminated and traj.num_steps < env.max_steps
    evaders = traj.task_positions["evader"]
    assert evaders.shape == (traj.num_steps + 1, 1, 2) and traj.caught[-1] == 1
    d = np.linalg.norm(traj.positions[-1] - evaders[-1], axis=-1)
    d = np.minimum(d, np.linalg.norm(100.0 - np.abs(traj.positions[-1] - evaders[-1]), axis=-1))
    assert d.min() < 8.0


def test_torus_copies_do_not_streak():
    W = 10.0
    path = np.array([[9.0, 5.0], [9.8, 5.0], [0.6, 5.0], [1.4, 5.0]])  # crosses x = W
    copies = _torus_copies(path, W, True)
    assert len(copies) == 2
    for c in copies:
        assert np.abs(np.diff(c, axis=0)).max() < 1.0  # no jump of ~W inside a polyline
    assert len(_torus_copies(path, W, False)) == 1


def test_render_episode_png(tmp_path):
    env = swarm.make("rendezvous", num_envs=1, num_agents=8, max_steps=10)
    out = swarm.render_episode(env, tmp_path / "sub" / "ep.png", gather_policy(), seed=0)
    assert out.is_file() and out.stat().st_size > 5_000
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size[0] >= 300
    assert sorted(p.name for p in out.parent.iterdir()) == ["ep.png"]  # no temporary files left


def test_render_animation_gif_frames(tmp_path):
    env = swarm.make("pursuit", num_envs=1, num_agents=4, max_steps=9, evader_policy="linear")
    traj = swarm.rollout(env, chase_policy(), seed=0)
    assert traj.num_steps == 9
    out = swarm.render_animation(traj, tmp_path / "ep.gif", every=2, fps=5, dpi=40, figsize=(3, 3))
    assert animation_frames(9, 2) == [0, 2, 4, 6, 8, 9]
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 6
    assert out.stat().st_size > 2_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.gif"]


def test_render_rejects_bad_source(tmp_path):
    with pytest.raises(TypeError):
        swarm.render_episode(object(), tmp_path / "x.png")


def test_spread_policy_disperses_the_circle():
    """From the circle start the scripted repulsion beats standing still and random actions on every
    dispersion score (the baselines of docs/results.md, 6.3), at full speed."""
    scores = {}
    for name, policy in [
        ("still", lambda obs, env: torch.zeros(env.num_envs, env.num_agents, 2)),
        ("random", random_policy(0)),
        ("spread", spread_policy()),
    ]:
        env = swarm.make("dispersion", num_envs=4, num_agents=10, dispersion_fn="min")
        obs = env.reset(seed=0, start="circle")
        for _ in range(env.max_steps - 1):
            action = policy(obs, env)
            obs, *_ = env.step(action)
        scores[name] = swarm.dispersion_score(env.positions, env.world_size, env.torus, "min")
        if name == "spread":
            assert torch.allclose(torch.linalg.vector_norm(action, dim=-1), torch.ones(4, 10))
    assert bool((scores["spread"] > 1.3 * scores["still"]).all()) and bool((scores["spread"] > scores["random"]).all())
