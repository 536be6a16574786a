"""The envs' per-step fast paths (memoized pairwise planes, off-diagonal slicing) give the reference numbers."""

from __future__ import annotations

import pytest
import torch

import swarm
from swarm.pursuit import AGENT_TO_AGENT as AA
from swarm.pursuit import EVADER_TO_AGENT as EA


def reference_agent_edges(env):
    cfg, flat = env.config, env.positions.reshape(-1, 2)
    if cfg.culling is None:
        s, r, n = swarm.full_edges(env.num_envs, env.num_agents)
    elif cfg.culling == "radius":
        s, r, n = swarm.radius_edges(
            env.positions, cfg.radius, env.world_size, env.torus, cfg.radius_method, cfg.cell_min_agents
        )
    else:
        s, r, n = swarm.knn_edges(env.positions, cfg.k, env.world_size, env.torus, cfg.knn_method, cfg.cell_min_agents)
    return s, r, n, swarm.edge_features(flat, flat, s, r, env.world_size, env.torus)


@pytest.mark.parametrize(
    "options",
    [
        dict(),
        dict(torus=False),
        dict(culling="radius", radius=3.0),
        dict(culling="knn", k=3),
        dict(culling="radius", radius=2.0, radius_method="cells", num_agents=30),
        dict(culling="knn", k=3, knn_method="cells", num_agents=30),
        dict(culling="knn", k=4, num_agents=300),
    ],
)
def test_homogeneous_observation_equals_reference_bit_for_bit(options):
    options = dict(dict(num_agents=9), **options)
    env = swarm.make("dispersion", num_envs=4, dispersion_fn="x", **options)
    env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(torch.rand(4, env.num_agents, 2) * 2 - 1)
    s, r, n, f = reference_agent_edges(env)
    assert torch.equal(obs.senders, s) and torch.equal(obs.receivers, r) and torch.equal(obs.n_edge, n)
    assert torch.equal(obs.edges, f)


@pytest.mark.parametrize(
    "options",
    [
        dict(),
        dict(culling="knn", k=1),
        dict(culling="radius", radius=30.0),
        dict(num_evaders=3, respawn=False, catch_radius=15.0),
    ],
)
def test_pursuit_evader_edges_equal_reference(options):
    env = swarm.make("pursuit", num_envs=3, num_agents=5, evader_policy="linear", **options)
    env.reset(seed=1)
    for _ in range(4):
        obs, *_ = env.step(torch.rand(3, 5, 2) * 2 - 1)
    cfg = env.config
    s, r, n = swarm.bipartite_edges(
        env.evader_positions,
        env.positions,
        cfg.culling,
        100.0,
        True,
        radius=cfg.radius,
        k=cfg.k,
        src_active=env.evader_active,
    )
    f = swarm.edge_features(env.evader_positions.reshape(-1, 2), env.positions.reshape(-1, 2), s, r, 100.0, True)
    assert torch.equal(obs.senders[EA], s) and torch.equal(obs.receivers[EA], r) and torch.equal(obs.edges[EA], f)
    s2, r2, n2, f2 = reference_agent_edges(env)
    assert torch.equal(obs.senders[AA], s2) and torch.equal(obs.edges[AA], f2)


def test_rewards_match_reference_functions():
    env = swarm.make("rendezvous", num_envs=3, num_agents=6, torus=False)
    env.reset(seed=2)
    a = torch.rand(3, 6, 2) * 2 - 1
    _, reward, _, _, info = env.step(a)
    mpd = swarm.mean_pairwise_distance(env.positions, 12.0, False)
    assert torch.allclose(info["mean_pairwise_distance"], mpd)
    assert torch.allclose(
        info["nearest_neighbor_distance"], swarm.nearest_neighbor_distance(env.positions, 12.0, False)
    )
    assert torch.allclose(reward, -(0.1 * swarm.velocity_penalty(a.clamp(-1, 1)) + mpd))


def test_memo_sees_in_place_state_changes():
    env = swarm.make("rendezvous", num_envs=2, num_agents=4, torus=False)
    env.reset(seed=0)
    before = env.observe().edges.clone()
    env.positions[0, 0] += 1.0  # in place: must invalidate the memoized planes
    after = env.observe().edges
    assert not torch.equal(before, after)
    s, r, n, f = reference_agent_edges(env)
    assert torch.equal(after, f)


def test_off_diagonal_matches_mask():
    t = torch.arange(2 * 4 * 4 * 3).reshape(2, 4, 4, 3)
    mask = ~torch.eye(4, dtype=torch.bool)
    assert torch.equal(swarm.off_diagonal(t), t[:, mask].reshape(2, 4, 3, 3))
    assert swarm.off_diagonal(torch.zeros(3, 1, 1)).shape == (3, 1, 0)
    cols = [torch.rand(2, 3), torch.rand(6)]
    assert torch.equal(swarm.stack_columns(cols), torch.stack([c.reshape(-1) for c in cols], 1))


def test_final_positions_are_the_state_before_the_autoreset():
    env = swarm.make("pursuit", num_envs=2, num_agents=2, max_steps=3, evader_policy="linear")
    env.reset(seed=0, start="circle")
    for _ in range(3):
        a = torch.rand(2, 2, 2) * 2 - 1
        prev = env.positions.clone()
        _, _, term, trunc, info = env.step(a)
    assert "final_positions" in info and "final_evader_positions" in info
    assert torch.allclose(info["final_positions"], swarm.wrap(prev + env.max_speed * a, 100.0, True))


@pytest.mark.parametrize("task", ["rendezvous", "pursuit", "box_clustering"])
def test_unculled_observations_share_their_structure_cache_step_to_step(task):
    # without culling the index tensors are the env's cached full edges: the layouts a model detects on one
    # step's graph are those of the next (no detection per step); with culling every step builds its own
    env = swarm.make(task, num_envs=3, num_agents=4, seed=0)
    first = env.reset(seed=0)
    first.cached(("probe",), lambda: 1)
    second, *_ = env.step(torch.zeros(3, 4, 2))
    assert second.peek_cached(("probe",)) == 1
    culled = swarm.make(task, num_envs=3, num_agents=4, seed=0, culling="knn", k=2)
    first = culled.reset(seed=0)
    first.cached(("probe",), lambda: 1)
    second, *_ = culled.step(torch.zeros(3, 4, 2))
    assert second.peek_cached(("probe",)) is None
