"""Pursuit with external (learned) evaders: per-node-type actions, the evader team's reward, evader edges."""

from __future__ import annotations

import pytest
import torch

import swarm
from swarm import AGENT, AGENT_TO_EVADER, EVADER, EVADER_TO_AGENT, EVADER_TO_EVADER, ActionError, ConfigError
from swarm.geometry import relative_vectors, vector_norm, wrap


def _env(**options):
    base = {"num_envs": 3, "num_agents": 4, "evader_policy": "external", "seed": 0}
    base.update(options)
    return swarm.make("pursuit", **base)


def _actions(env, agent=0.0, evader=0.5):
    B, N, M = env.num_envs, env.num_agents, env.num_evaders
    return {AGENT: torch.full((B, N, 2), agent), EVADER: torch.full((B, M, 2), evader)}


def test_action_nodes_and_dict_actions_of_a_scripted_env():
    env = swarm.make("pursuit", num_envs=2, num_agents=3, seed=0)
    assert env.action_nodes == {AGENT: 3}
    twin = swarm.make("pursuit", num_envs=2, num_agents=3, seed=0)
    env.reset(seed=4)
    twin.reset(seed=4)
    a = torch.rand(2, 3, 2) * 2 - 1
    _, r1, *_ = env.step(a)
    _, r2, *_ = twin.step({AGENT: a})  # the dict form of the same step
    assert torch.equal(r1, r2) and torch.equal(env.positions, twin.positions)
    assert torch.equal(env.evader_positions, twin.evader_positions)
    with pytest.raises(ActionError, match=r"expected a dict with the keys \['agent'\]"):
        env.step({AGENT: a, EVADER: torch.zeros(2, 1, 2)})


def test_external_evaders_move_by_their_actions():
    env = _env(num_evaders=2)
    assert env.action_nodes == {AGENT: 4, EVADER: 2}
    env.reset(seed=1)
    before = env.evader_positions.clone()
    e = torch.tensor([1.5, -0.5]).expand(3, 2, 2)
    env.step({AGENT: torch.zeros(3, 4, 2), EVADER: e})  # clipped to [-1, 1] per axis
    clipped = torch.tensor([1.0, -0.5])
    expected = wrap(before + env.evader_speed * clipped, env.world_size, env.torus)
    assert int(env._catches.sum()) == 0  # no catch, so no respawn
    torch.testing.assert_close(env.evader_positions, expected)
    torch.testing.assert_close(env.evader_velocities, (clipped * env.evader_speed / env.max_speed).expand(3, 2, 2))
    torch.testing.assert_close(env.evader_headings, (clipped / clipped.norm()).expand(3, 2, 2))


def test_single_evader_reward_is_zero_sum_in_the_task_term():
    env = _env(num_evaders=1, distance_penalty="mean")
    env.reset(seed=2)
    acts = _actions(env, agent=0.3, evader=-0.7)
    _, reward, _, _, info = env.step(acts)
    c_v, c_d = env.velocity_coef, env.config.distance_coef
    dp = info["distance_penalty"]
    torch.testing.assert_close(reward, -(c_v * 0.18 + c_d * dp))
    torch.testing.assert_close(info["evader_reward"], c_d * dp - c_v * 0.98)
    assert "evader_reward" in env.metric_names


def test_multi_evader_reward_counts_catches_against_the_evaders():
    env = _env(num_evaders=2, num_agents=2)
    env.reset(seed=0)
    # agent 0 of world 0 on evader 0: one catch there
    pos = env.positions.clone()
    ev = env.evader_positions.clone()
    ev[0, 0] = pos[0, 0]
    env.set_state(evader_positions=ev)
    _, reward, _, _, info = env.step(_actions(env, agent=0.0, evader=0.0))
    assert info["caught"].tolist()[0] == 1
    torch.testing.assert_close(info["evader_reward"], -info["caught"].to(reward.dtype))


def test_bad_actions_are_one_line_errors_before_the_state_moves():
    env = _env(num_evaders=2)
    env.reset(seed=0)
    state = env.get_state()
    bad = [
        (torch.zeros(3, 4, 2), r"pass a dict \{'agent': \[B, 4, 2\], 'evader': \[B, 2, 2\]\}"),
        ({AGENT: torch.zeros(3, 4, 2)}, r"expected a dict with the keys \['agent', 'evader'\]"),
        ({AGENT: torch.zeros(3, 4, 2), EVADER: torch.zeros(3, 3, 2)}, r"actions\['evader'\]: expected shape"),
        (
            {AGENT: torch.zeros(3, 4, 2), EVADER: torch.full((3, 2, 2), float("nan"))},
            r"actions\['evader'\]: expected finite",
        ),
        ({AGENT: torch.zeros(3, 4, 2), EVADER: torch.zeros(3, 2, 2, dtype=torch.int64)}, r"floating point"),
    ]
    for actions, message in bad:
        with pytest.raises(ActionError, match=message) as info:
            env.step(actions)
        assert "\n" not in str(info.value)
    after = env.get_state()
    for key, value in state.items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, after[key]), key


def test_evader_edges_mirror_the_agent_edges_and_follow_the_culling():
    env = _env(num_evaders=3, culling=None)
    obs = env.reset(seed=3)
    B, N, M = 3, 4, 3
    assert set(obs.edge_types) == {swarm.AGENT_TO_AGENT, EVADER_TO_AGENT, AGENT_TO_EVADER, EVADER_TO_EVADER}
    flat_a, flat_e = env.positions.reshape(-1, 2), env.evader_positions.reshape(-1, 2)
    s, r = obs.senders[AGENT_TO_EVADER], obs.receivers[AGENT_TO_EVADER]
    assert obs.n_edge[AGENT_TO_EVADER].tolist() == [N * M] * B
    expected = swarm.edge_features(flat_a, flat_e, s, r, env.world_size, env.torus)
    torch.testing.assert_close(obs.edges[AGENT_TO_EVADER], expected)
    assert torch.equal(s // N, r // M)  # within a world
    s, r = obs.senders[EVADER_TO_EVADER], obs.receivers[EVADER_TO_EVADER]
    assert obs.n_edge[EVADER_TO_EVADER].tolist() == [M * (M - 1)] * B and bool((s != r).all())
    expected = swarm.edge_features(flat_e, flat_e, s, r, env.world_size, env.torus)
    torch.testing.assert_close(obs.edges[EVADER_TO_EVADER], expected)
    assert env.edge_feature_sizes[AGENT_TO_EVADER] == 3

    knn = _env(num_evaders=3, culling="knn", k=2)
    obs = knn.reset(seed=3)
    assert obs.n_edge[AGENT_TO_EVADER].tolist() == [M * 2] * B
    v = relative_vectors(knn.positions[:, None, :, :], knn.evader_positions[:, :, None, :], knn.world_size, knn.torus)
    d = vector_norm(v)  # [B, M, N] agent - evader, minimum image
    nearest = d.topk(2, dim=-1, largest=False).indices.sort(-1).values
    s, r = obs.senders[AGENT_TO_EVADER], obs.receivers[AGENT_TO_EVADER]
    got = (s % N).view(B, M, 2).sort(-1).values
    assert torch.equal(got, nearest)


def test_inactive_evaders_lose_their_edges():
    env = _env(num_evaders=3, respawn=False)
    env.reset(seed=0)
    active = torch.tensor([[True, False, True]] * 3)
    env.set_state(evader_active=active)
    obs = env.observe()
    M = 3
    for et in (AGENT_TO_EVADER, EVADER_TO_EVADER):
        r = obs.receivers[et]
        assert bool(active.reshape(-1)[r].all()), et
    assert bool(active.reshape(-1)[obs.senders[EVADER_TO_EVADER]].all())
    assert obs.n_edge[AGENT_TO_EVADER].tolist() == [2 * 4] * 3
    assert obs.n_edge[EVADER_TO_EVADER].tolist() == [2] * 3
    assert env.num_evaders == M


def test_evader_edges_option_gives_a_scripted_evader_the_same_observation_structure():
    scripted = swarm.make("pursuit", num_envs=2, num_agents=3, evader_edges=True, seed=0)
    external = swarm.make("pursuit", num_envs=2, num_agents=3, evader_policy="external", seed=0)
    a, b = scripted.reset(seed=0), external.reset(seed=0)
    assert a.edge_types == b.edge_types and scripted.action_nodes == {AGENT: 3}
    plain = swarm.make("pursuit", num_envs=2, num_agents=3, seed=0).reset(seed=0)
    assert set(plain.edge_types) == {swarm.AGENT_TO_AGENT, EVADER_TO_AGENT}  # unchanged default
    with pytest.raises(ConfigError, match="evader_edges: expected a bool"):
        swarm.make("pursuit", num_envs=1, num_agents=2, evader_edges=1)


def test_external_state_round_trip_is_bit_identical():
    env = _env(num_evaders=2)
    env.reset(seed=5)
    gen = torch.Generator().manual_seed(0)

    def acts():
        return {
            AGENT: torch.rand(3, 4, 2, generator=gen) * 2 - 1,
            EVADER: torch.rand(3, 2, 2, generator=gen) * 2 - 1,
        }

    for _ in range(3):
        env.step(acts())
    saved, seq = env.get_state(), [acts() for _ in range(6)]
    first = [env.step(a)[1].clone() for a in seq]
    twin = _env(num_evaders=2)
    twin.load_state(saved)
    second = [twin.step(a)[1].clone() for a in seq]
    assert all(torch.equal(x, y) for x, y in zip(first, second))
    assert torch.equal(env.evader_positions, twin.evader_positions)
