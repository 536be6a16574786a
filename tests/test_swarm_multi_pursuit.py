"""Multi-evader pursuit as in ma_envs (ridge evaders, respawn, 1024 steps) and the agents' evader
observation radius ``evader_edge_radius`` (evader information beyond it only through multi-hop messages)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

import swarm
from swarm import ConfigError
from swarm.geometry import minimum_image
from swarm.pursuit import AGENT_TO_AGENT, EVADER_TO_AGENT

CONFIG = Path(__file__).resolve().parent.parent / "experiments" / "configs" / "pursuit-multi-ma-envs.toml"
W = 100.0


def _multi_env(num_envs: int = 3, **options):
    """The options of experiments/configs/pursuit-multi-ma-envs.toml, as a swarm env (overridable)."""
    from ppo import make_config
    from ppo.train import make_env

    config = make_config("pursuit", str(CONFIG))
    if options:
        import attrs

        config = attrs.evolve(config, env=attrs.evolve(config.env, options={**config.env.options, **options}))
    return make_env(config, num_envs=num_envs)


def test_the_multi_ma_envs_config_file_builds_the_faithful_task():
    from ppo import make_config

    config = make_config("pursuit", str(CONFIG))
    assert (config.policy.num_hops, config.policy.reducer) == (2, "mean")
    assert not config.train.reset_each_iteration and config.train.start == "random"
    env = _multi_env(num_envs=2)
    cfg = env.config
    assert (cfg.world_size, cfg.torus, cfg.max_steps, env.num_agents, env.num_evaders) == (W, True, 1024, 50, 5)
    assert (cfg.evader_policy, env.evader_speed, env.max_speed, env.catch_radius) == ("ridge", 2.0, 1.0, 2.0)
    assert cfg.evader_obs_radius == pytest.approx(W * math.sqrt(2)) and cfg.evader_max_visible == 10
    assert env.multi and cfg.respawn and env.velocity_coef == 0.0 and cfg.spawn_margin == 0.05


def test_catches_per_episode_is_the_sum_of_the_steps_catches_and_the_return():
    """Ridge evaders against chase: every catch counted once (the step's ``caught`` adds up to the episode's
    ``episode_catches``, which is the return: the reward counts catches), 5 evaders in play throughout, all
    inside the torus, and respawned evaders inside [5, 95]^2 with no velocity."""
    env = _multi_env(num_envs=4, max_steps=120)
    policy = swarm.chase_policy()
    obs = env.reset(seed=3)
    total = torch.zeros(4, dtype=torch.int64)
    for step in range(120):
        before = env.evader_positions
        obs, reward, terminated, truncated, info = env.step(policy(obs, env))
        assert env.evader_positions.shape == (4, 5, 2) and bool(env.evader_active.all())
        assert bool((env.evader_positions >= 0).all()) and bool((env.evader_positions < W).all())
        total += info["caught"]
        assert torch.equal(info["episode_catches"], total)
        assert torch.equal(reward, info["caught"].to(reward.dtype))
        assert not bool(terminated.any()) and bool(truncated.all()) == (step == 119)
        if bool(info["caught"].any()) and step < 119:
            jump = minimum_image(env.evader_positions - before, W, True).norm(dim=-1)
            moved = jump > env.evader_speed + 1e-4  # farther than one step: respawned
            respawned = env.evader_positions[moved]
            assert respawned.numel() > 0 and bool(((respawned >= 5) & (respawned <= 95)).all())
            assert bool((env.evader_velocities[moved] == 0).all())
    assert int(total.sum()) > 0  # chase catches some ridge evaders in 120 steps
    assert torch.allclose(info["episode_return"], total.to(info["episode_return"].dtype))
    assert bool((env._catches == 0).all())  # the autoreset started a new count


def test_two_agents_on_one_evader_are_one_catch_and_a_respawned_evader_is_not_caught_again():
    env = swarm.make(
        "pursuit", num_envs=1, num_agents=3, num_evaders=2, evader_speed_ratio=0.0, catch_radius=2.0, seed=0
    )
    env.reset(seed=0)
    env.set_state(
        positions=torch.tensor([[[20.5, 20.0], [19.0, 20.5], [80.0, 80.0]]]),
        evader_positions=torch.tensor([[[20.0, 20.0], [50.0, 50.0]]]),
    )
    _, reward, _, _, info = env.step(torch.zeros(1, 3, 2))
    assert info["caught"].item() == 1 and reward.item() == 1.0
    respawned = env.evader_positions[0, 0]
    assert (respawned - torch.tensor([20.0, 20.0])).norm() > 2.0  # (seed 0) away from both agents
    _, _, _, _, info = env.step(torch.zeros(1, 3, 2))  # the agents stay where the evader was
    assert info["caught"].item() == 0 and info["episode_catches"].item() == 1


def test_catch_across_the_torus_border_and_ridge_evaders_wrap():
    env = swarm.make("pursuit", num_envs=1, num_agents=2, num_evaders=2, evader_speed_ratio=0.0, catch_radius=2.0)
    env.reset(seed=0)
    env.set_state(
        positions=torch.tensor([[[0.5, 50.0], [50.0, 0.4]]]),
        evader_positions=torch.tensor([[[99.5, 50.0], [50.0, 99.2]]]),
    )
    _, _, _, _, info = env.step(torch.zeros(1, 2, 2))
    assert info["caught"].item() == 2  # minimum-image distances 1.0 and 1.2
    ridge = _multi_env(num_envs=1)
    ridge.reset(seed=0)
    agents = torch.rand(1, 50, 2, generator=torch.Generator().manual_seed(0)) * 40 + 30
    agents[0, 0] = torch.tensor([2.0, 50.0])  # evader 0's nearest agent: it flees away from it, to -x
    evaders = torch.tensor([[[0.5, 50.0], [60.0, 60.0], [70.0, 70.0], [70.0, 71.0], [71.0, 70.0]]])
    ridge.set_state(positions=agents, evader_positions=evaders)
    ridge.step(torch.zeros(1, 50, 2))
    assert ridge.evader_positions[0, 0, 0].item() > 99.0  # crossed x = 0 and wrapped
    assert ridge.evader_velocities[0, 0].norm().item() == pytest.approx(2.0, abs=1e-4)  # 2x, minimum image


# ----------------------------------------------------------------------------- evader_edge_radius


def test_evader_edge_radius_culls_evader_edges_only():
    env = swarm.make(
        "pursuit", num_envs=2, num_agents=6, num_evaders=2, evader_edge_radius=30.0, culling="knn", k=2, seed=0
    )
    obs = env.reset(seed=1)
    _, d = env._source_planes(env.evader_positions)  # [B, N, M]
    receivers = obs.receivers[EVADER_TO_AGENT] - torch.arange(2).repeat_interleave(obs.n_edge[EVADER_TO_AGENT]) * 6
    senders = obs.senders[EVADER_TO_AGENT] - torch.arange(2).repeat_interleave(obs.n_edge[EVADER_TO_AGENT]) * 2
    world = torch.arange(2).repeat_interleave(obs.n_edge[EVADER_TO_AGENT])
    expected = int((d < 30.0).sum())
    assert obs.senders[EVADER_TO_AGENT].numel() == expected > 0
    assert bool((d[world, receivers, senders] < 30.0).all()) and expected < 24
    assert obs.n_edge[AGENT_TO_AGENT].tolist() == [12, 12]  # kNN (k = 2) still culls the agent edges
    full = swarm.make("pursuit", num_envs=2, num_agents=6, num_evaders=2, culling="knn", k=2, seed=0).reset(seed=1)
    assert full.n_edge[EVADER_TO_AGENT].tolist() == [12, 12]  # without it: kNN evaders (min(k, M) = 2 each)


@pytest.mark.parametrize("value", [0.0, -1.0, float("inf"), "10", True])
def test_bad_evader_edge_radius_is_a_one_line_config_error(value):
    with pytest.raises(ConfigError, match=r"^evader_edge_radius: expected None or a finite number > 0"):
        swarm.make("pursuit", evader_edge_radius=value)


def _chain_env():
    """Evader at (50, 50); agent 0 at 5 from it (sees it), agent 1 at 12 from agent 0 and 17 from the
    evader (beyond the evader radius 10, within the communication radius 15 of agent 0 only), agent 2
    at 12 from agent 1 (29 from the evader, 24 from agent 0)."""
    env = swarm.make(
        "pursuit",
        num_envs=1,
        num_agents=3,
        evader_speed_ratio=0.0,
        culling="radius",
        radius=15.0,
        evader_edge_radius=10.0,
        obs_velocity=True,
        seed=0,
    )
    env.reset(seed=0)
    agents = torch.tensor([[[55.0, 50.0], [67.0, 50.0], [79.0, 50.0]]])
    env.set_state(positions=agents, evader_positions=torch.tensor([[[50.0, 50.0]]]))
    return env, agents


def _actions(policy, env, agents, evader):
    env.set_state(positions=agents, evader_positions=torch.tensor([[evader]]))
    return policy.action_mean(env.observe()).detach()


@pytest.mark.parametrize("hops", [1, 2, 3])
def test_evader_information_beyond_the_radius_comes_only_through_hops(hops):
    """Moving the evader (within agent 0's radius only, so no edge appears or goes) changes agent 1's
    action only with >= 2 hops (through agent 0) and agent 2's only with >= 3 (through agents 1 and 0)."""
    from ppo import GNNActorCritic
    from ppo.config import PolicyConfig

    env, agents = _chain_env()
    obs = env.observe()
    assert obs.n_edge[EVADER_TO_AGENT].tolist() == [1] and obs.receivers[EVADER_TO_AGENT].tolist() == [0]
    assert sorted(zip(obs.senders[AGENT_TO_AGENT].tolist(), obs.receivers[AGENT_TO_AGENT].tolist())) == [
        (0, 1),
        (1, 0),
        (1, 2),
        (2, 1),
    ]
    torch.manual_seed(0)
    policy = GNNActorCritic(obs, 2, PolicyConfig(num_hops=hops, latent_size=8), agent_type=env.agent_type)
    a = _actions(policy, env, agents, [50.0, 50.0])
    b = _actions(policy, env, agents, [50.0, 53.0])  # still 5.8 from agent 0, beyond 10 of agents 1, 2
    assert env.observe().n_edge[EVADER_TO_AGENT].tolist() == [1]
    changed = (a - b).abs().amax(-1) > 1e-6  # [N]
    assert changed.tolist() == [True, hops >= 2, hops >= 3]


def test_baseline_bench_reports_catches_per_episode(tmp_path):
    import json

    from bench.eval_pursuit_baselines import main

    out = tmp_path / "b.json"
    argv = ["--config", str(CONFIG), "--episodes", "3", "--starts", "random", "--policies", "chase,random"]
    assert main([*argv, "--max-steps", "40", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["results"]
    chase = rows[0]
    assert len(chase["episode_catches"]) == 3 and chase["catches_per_episode"] > 0
    assert chase["catches_per_episode"] == pytest.approx(sum(chase["episode_catches"]) / 3)
    assert chase["catches_per_episode"] == pytest.approx(chase["mean_return"])  # the reward counts catches
    assert chase["catches_low"] <= chase["catches_per_episode"] <= chase["catches_high"]


@pytest.mark.parametrize("hops", [1, 2, 3, 4])
def test_hop_limited_chase_moves_the_agents_a_chain_of_hops_reaches(hops):
    env, _ = _chain_env()
    actions = swarm.hop_limited_chase_policy(hops)(env.observe(), env)[0]  # [N, 2]
    moving = actions.norm(dim=-1) > 0
    assert moving.tolist() == [True, hops >= 2, hops >= 3]
    assert torch.allclose(actions[moving], torch.tensor([-1.0, 0.0]).expand(int(moving.sum()), 2))  # to the evader


def test_hop_limited_chase_without_culling_is_chase_and_rejects_bad_hops():
    env = swarm.make("pursuit", num_envs=3, num_agents=6, num_evaders=2, seed=0)
    obs = env.reset(seed=2)
    assert torch.equal(swarm.hop_limited_chase_policy(1)(obs, env), swarm.chase_policy()(obs, env))
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="^hops: expected an int >= 1"):
            swarm.hop_limited_chase_policy(bad)
