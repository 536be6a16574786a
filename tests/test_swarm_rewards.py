"""swarm rewards on hand-built states: every formula, its sign and its units."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import swarm


def env_at(name, positions, **options):
    """An env of B = 1 world in float64 with the given agent positions [N, 2]."""
    p = torch.tensor(positions, dtype=torch.float64)[None]
    env = swarm.make(name, num_envs=1, num_agents=p.shape[1], dtype="float64", **options)
    env.reset(seed=0)
    env.set_state(positions=p)
    return env


def zero(env):
    return torch.zeros(env.num_envs, env.num_agents, 2, dtype=torch.float64)


def test_rendezvous_distance_penalty_345_triangle():
    env = env_at("rendezvous", [[1.0, 1.0], [4.0, 1.0], [1.0, 5.0]], torus=False, world_size=12.0)
    _, reward, _, _, info = env.step(zero(env))
    assert info["mean_pairwise_distance"].item() == pytest.approx(4.0 / 12.0)  # (3 + 4 + 5) / 3 / W
    assert info["velocity_penalty"].item() == 0.0
    assert reward.item() == pytest.approx(-4.0 / 12.0)


def test_rendezvous_velocity_penalty_uses_clipped_action_and_coefficient():
    env = env_at(
        "rendezvous",
        [[1.0, 1.0], [4.0, 1.0], [1.0, 5.0]],
        torus=False,
        world_size=12.0,
        velocity_coef=0.5,
        distance_coef=2.0,
    )
    a = torch.tensor([[[3.0, -0.5], [3.0, -0.5], [3.0, -0.5]]], dtype=torch.float64)  # clipped to (1, -0.5)
    _, reward, _, _, info = env.step(a)
    assert info["velocity_penalty"].item() == pytest.approx(1.25)
    # all moved by the same vector (0.24, -0.12): distances unchanged
    assert torch.allclose(env.positions[0, 0], torch.tensor([1.24, 0.88], dtype=torch.float64))
    assert reward.item() == pytest.approx(-(0.5 * 1.25 + 2.0 * 4.0 / 12.0))


def test_rendezvous_uses_minimum_image_on_torus():
    env = env_at("rendezvous", [[0.5, 6.0], [11.5, 6.0]], world_size=12.0)
    _, reward, _, _, info = env.step(zero(env))
    assert info["mean_pairwise_distance"].item() == pytest.approx(1.0 / 12.0)
    bordered = env_at("rendezvous", [[0.5, 6.0], [11.5, 6.0]], world_size=12.0, torus=False)
    _, reward, _, _, info = bordered.step(zero(bordered))
    assert info["mean_pairwise_distance"].item() == pytest.approx(11.0 / 12.0)


def test_default_velocity_coefficient():
    env = env_at("rendezvous", [[1.0, 1.0], [1.0, 1.0]], torus=False)
    _, reward, _, _, _ = env.step(torch.ones(1, 2, 2, dtype=torch.float64) * torch.tensor([1.0, 0.0]))
    assert reward.item() == pytest.approx(-0.1)


LINE = [[1.0, 6.0], [2.0, 6.0], [4.0, 6.0]]  # pair distances 1, 3, 2 (W = 12, bordered)


@pytest.mark.parametrize(
    "fn,expected",
    [
        ("x", (1 + 3 + 2) / 3 / 12),
        ("mean", (1 + 3 + 2) / 3 / 12),
        ("x^2", (1 + 9 + 4) / 3 / 144),
        ("sqrt", (math.sqrt(1 / 12) + math.sqrt(3 / 12) + math.sqrt(2 / 12)) / 3),
        ("min", (1 + 1 + 2) / 3 / 12),  # nearest neighbours: 1, 1, 2
        ("max", (3 + 2 + 3) / 3 / 12),  # farthest agents: 3, 2, 3
    ],
)
def test_dispersion_scores_hand_built(fn, expected):
    env = env_at("dispersion", LINE, torus=False, world_size=12.0, dispersion_fn=fn)
    _, reward, _, _, info = env.step(zero(env))
    assert info["dispersion_score"].item() == pytest.approx(expected)
    assert info["distance_penalty"].item() == pytest.approx(-expected)
    assert reward.item() == pytest.approx(expected)  # reward = -(v_p + d_p) = S with zero actions


def test_dispersion_min_ignores_self_distance():
    # if the zero diagonal were included, "min" would be 0 for every state
    pos = torch.tensor([[[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]]], dtype=torch.float64)
    assert swarm.dispersion_score(pos, 10.0, False, "min").item() == pytest.approx((3 + 3 + 4) / 3 / 10)
    assert swarm.nearest_neighbor_distance(pos, 10.0, False).item() == pytest.approx((3 + 3 + 4) / 3 / 10)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), min_size=3, max_size=8, unique=True),
    st.floats(1.1, 3.0),
    st.sampled_from(["x", "x^2", "sqrt", "min", "max"]),
)
def test_dispersion_reward_grows_with_spread(offsets, scale, fn):
    """Scaling a configuration up about the centre (more spread) never lowers any dispersion reward."""
    W = 100.0
    base = torch.tensor(offsets, dtype=torch.float64) * 10.0
    if torch.pdist(base).min() < 1e-3:
        return
    small = (50.0 + base)[None]
    large = (50.0 + scale * base)[None]
    s_small = swarm.dispersion_score(small, W, False, fn)
    s_large = swarm.dispersion_score(large, W, False, fn)
    assert s_large.item() > s_small.item()
    env = swarm.make(
        "dispersion", num_envs=2, num_agents=len(offsets), world_size=W, torus=False, dispersion_fn=fn, dtype="float64"
    )
    env.reset(seed=0)
    env.set_state(positions=torch.cat([small, large]))
    _, reward, _, _, _ = env.step(torch.zeros(2, len(offsets), 2, dtype=torch.float64))
    assert reward[1] > reward[0]


@pytest.mark.parametrize("mode,expected", [("min", -0.1), ("mean", -0.2)])
def test_single_pursuit_distance_penalty(mode, expected):
    env = swarm.make(
        "pursuit", num_envs=1, num_agents=2, dtype="float64", evader_speed_ratio=0.0, distance_penalty=mode, torus=False
    )
    env.reset(seed=0)
    env.set_state(
        positions=torch.tensor([[[60.0, 50.0], [50.0, 80.0]]]), evader_positions=torch.tensor([[[50.0, 50.0]]])
    )
    _, reward, terminated, _, info = env.step(torch.zeros(1, 2, 2, dtype=torch.float64))
    assert info["min_evader_distance"].item() == pytest.approx(0.1)
    assert info["mean_evader_distance"].item() == pytest.approx(0.2)
    assert reward.item() == pytest.approx(expected)
    assert not terminated.item()


def test_pursuit_evader_distance_minimum_image():
    env = swarm.make("pursuit", num_envs=1, num_agents=1, dtype="float64", evader_speed_ratio=0.0)
    env.reset(seed=0)
    env.set_state(positions=torch.tensor([[[1.0, 50.0]]]), evader_positions=torch.tensor([[[97.0, 50.0]]]))
    _, reward, _, _, info = env.step(torch.zeros(1, 1, 2, dtype=torch.float64))
    assert info["min_evader_distance"].item() == pytest.approx(0.04)


def test_multi_pursuit_reward_counts_catches_minus_velocity():
    env = swarm.make(
        "pursuit", num_envs=1, num_agents=2, num_evaders=3, dtype="float64", evader_speed_ratio=0.0, velocity_coef=0.5
    )
    env.reset(seed=0)
    env.set_state(
        positions=torch.tensor([[[10.0, 10.0], [30.0, 30.0]]]),
        evader_positions=torch.tensor([[[10.5, 10.0], [31.0, 30.0], [70.0, 70.0]]]),
    )
    a = torch.zeros(1, 2, 2, dtype=torch.float64)
    a[0, 0, 0] = 0.5  # moves 0.5 * 1.0 = 0.5 units: onto evader 0
    _, reward, terminated, _, info = env.step(a)
    assert info["caught"].item() == 2  # d(agent0, ev0) = 0 < 2, d(agent1, ev1) = 1 < 2
    assert reward.item() == pytest.approx(2 - 0.5 * (0.25 / 2))
    assert not terminated.item()


# ---------------------------------------------------------------- all-pairs terms of large swarms

import swarm.rewards as rewards_module  # noqa: E402


def positions(B, N, W, seed, dtype=torch.float64):
    return torch.rand(B, N, 2, generator=torch.Generator().manual_seed(seed), dtype=dtype) * W


@pytest.mark.parametrize("torus", [True, False])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_chunked_pair_means_equal_dense(torus, dtype, monkeypatch):
    monkeypatch.setattr(rewards_module, "_CHUNK_ELEMENTS", 64)  # many chunks of a few rows
    p = positions(3, 37, 10.0, seed=1, dtype=dtype)
    got = swarm.pair_means_chunked(p, 10.0, torus, ("x", "x^2", "sqrt", "max"))
    rtol = 1e-6 if dtype == torch.float32 else 1e-12
    for fn in ("x", "x^2", "sqrt"):
        dense = swarm.dispersion_score(p, 10.0, torus, fn)
        assert torch.allclose(got[fn], dense, rtol=rtol, atol=0), fn
        assert got[fn].dtype == dtype
    assert torch.equal(got["max"], swarm.dispersion_score(p, 10.0, torus, "max"))  # a maximum: bit for bit
    assert torch.allclose(
        swarm.mean_pairwise_distance(p, 10.0, torus, method="chunked"),
        swarm.mean_pairwise_distance(p, 10.0, torus),
        rtol=rtol,
        atol=0,
    )


@pytest.mark.parametrize("torus", [True, False])
def test_nearest_neighbor_distance_cells_equal_dense_bit_for_bit(torus):
    for dtype in (torch.float32, torch.float64):
        p = positions(2, 300, 30.0, seed=2, dtype=dtype)
        assert torch.equal(
            swarm.nearest_neighbor_distance(p, 30.0, torus, method="cells"),
            swarm.nearest_neighbor_distance(p, 30.0, torus),
        )
        assert torch.equal(
            swarm.dispersion_score(p, 30.0, torus, "min", method="chunked"),
            swarm.dispersion_score(p, 30.0, torus, "min"),
        )


def test_sample_pairs_balanced_distinct_pairs():
    N, m = 101, 7
    i, j = swarm.sample_pairs(N, m)
    assert i.shape == j.shape == (N * m,)
    assert bool((i != j).all())
    pairs = {(min(a, b), max(a, b)) for a, b in zip(i.tolist(), j.tolist())}
    assert len(pairs) == N * m  # distinct unordered pairs
    assert torch.bincount(torch.cat([i, j]), minlength=N).tolist() == [2 * m] * N  # every agent 2m times
    assert torch.equal(swarm.sample_pairs(N, m)[0], i)  # a fixed function of (N, partners, seed)
    with pytest.raises(ValueError, match="partners"):
        swarm.sample_pairs(10, 5)


@pytest.mark.parametrize("torus", [True, False])
def test_sampled_pair_means_with_every_pair_equal_exact(torus):
    # odd N and partners = (N - 1) / 2: the sample holds every unordered pair once
    N = 31
    p = positions(2, N, 10.0, seed=3)
    pairs = swarm.sample_pairs(N, (N - 1) // 2)
    got = swarm.pair_means_sampled(p, 10.0, torus, ("x", "x^2", "sqrt"), pairs)
    for fn in ("x", "x^2", "sqrt"):
        assert torch.allclose(got[fn], swarm.dispersion_score(p, 10.0, torus, fn), rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="max"):
        swarm.pair_means_sampled(p, 10.0, torus, ("max",), pairs)


def test_sampled_mean_pairwise_distance_is_accurate_for_spread_agents():
    p = positions(4, 3000, 100.0, seed=4)
    exact = swarm.mean_pairwise_distance(p, 100.0, True, method="chunked")
    sampled = swarm.mean_pairwise_distance(p, 100.0, True, method="sampled", pairs=swarm.sample_pairs(3000, 32))
    assert float(((sampled - exact).abs() / exact).max()) < 5e-3  # about 0.3 / sqrt(96000) ~ 1e-3 expected


@pytest.mark.parametrize("torus", [True, False])
def test_all_pairs_closer_equals_dense(torus):
    W = 10.0
    g = torch.Generator().manual_seed(5)
    centre = torch.rand(40, 1, 2, generator=g, dtype=torch.float64) * W
    spread = torch.rand(40, 1, 1, generator=g, dtype=torch.float64) * 3.0
    p = swarm.wrap(centre + spread * (torch.rand(40, 25, 2, generator=g, dtype=torch.float64) - 0.5), W, torus)
    dense_max = swarm.pairwise_distances(p, W, torus).amax(dim=(1, 2)) / W
    for limit in (0.05, 0.1, 0.2, float(dense_max[0]), float(dense_max[1]) * (1 + 1e-12)):
        assert torch.equal(swarm.all_pairs_closer(p, W, torus, limit), dense_max < limit)
