"""swarm culling: full, radius (dense and cell list) and kNN graphs against brute-force references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import swarm
import swarm.culling as culling_module


def brute_force_radius(pos: np.ndarray, r: float, W: float, torus: bool) -> set[tuple[int, int]]:
    """(sender, receiver) global rows with 0 < d < r, by explicit loops over pairs (float64)."""
    B, N, _ = pos.shape
    out = set()
    for b in range(B):
        for i in range(N):
            for j in range(N):
                dx, dy = pos[b, j] - pos[b, i]
                if torus:
                    dx -= W * round(dx / W)
                    dy -= W * round(dy / W)
                d = math.hypot(dx, dy)
                if 0 < d < r:
                    out.add((b * N + j, b * N + i))
    return out


def numpy_radius(pos: np.ndarray, r: float, W: float, torus: bool) -> set[tuple[int, int]]:
    """Vectorized numpy brute force over all N^2 pairs (for N = 1000)."""
    B, N, _ = pos.shape
    v = pos[:, None, :, :] - pos[:, :, None, :]
    if torus:
        v = v - W * np.round(v / W)
    d = np.sqrt((v**2).sum(-1))
    b, i, j = np.nonzero((d > 0) & (d < r))
    return set(zip((b * N + j).tolist(), (b * N + i).tolist()))


def edge_set(s, r) -> set[tuple[int, int]]:
    return set(zip(s.tolist(), r.tolist()))


def random_positions(B, N, W, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(B, N, 2, generator=g, dtype=dtype) * W


@pytest.mark.parametrize("torus", [True, False])
@pytest.mark.parametrize("method", ["dense", "cells"])
def test_radius_exact_and_symmetric_small(torus, method):
    W, r = 10.0, 3.0
    pos = random_positions(3, 25, W, seed=1)
    s, rc, n = swarm.radius_edges(pos, r, W, torus, method=method)
    edges = edge_set(s, rc)
    assert edges == brute_force_radius(pos.numpy(), r, W, torus)
    assert edges == {(b, a) for a, b in edges}  # symmetric
    assert len(edges) == len(s)  # no duplicates
    assert n.tolist() == [sum(1 for (_, rr) in edges if rr // 25 == b) for b in range(3)]


@pytest.mark.parametrize("torus", [True, False])
def test_radius_cell_list_large_n_matches_brute_force(torus, monkeypatch):
    W, r, N = 100.0, 4.0, 1000
    pos = random_positions(2, N, W, seed=2)
    expected = numpy_radius(pos.numpy(), r, W, torus)

    # The cell-list path must never build the N^2 distance matrix.
    def forbidden(*args, **kwargs):
        raise AssertionError("cell list path materialized all pairs")

    monkeypatch.setattr(culling_module, "pairwise_distances", forbidden)
    s, rc, n = swarm.radius_edges(pos, r, W, torus, method="auto", cell_min_agents=256)
    edges = edge_set(s, rc)
    assert edges == expected
    assert edges == {(b, a) for a, b in edges}
    assert int(n.sum()) == len(expected)
    # grouped world after world, sorted by receiver
    assert bool((rc[1:] >= rc[:-1]).all())


def test_radius_cells_and_dense_identical_float32():
    pos = random_positions(4, 400, 50.0, seed=5, dtype=torch.float32)
    for torus in (True, False):
        a = swarm.radius_edges(pos, 2.7, 50.0, torus, method="dense")
        b = swarm.radius_edges(pos, 2.7, 50.0, torus, method="cells")
        for x, y in zip(a, b):
            assert torch.equal(x, y)


def test_radius_cells_across_torus_seam():
    # agents hugging the seam of the torus see each other through it
    pos = torch.tensor([[[0.1, 5.0], [9.9, 5.0], [5.0, 0.05], [5.0, 9.95], [5.0, 5.0]]], dtype=torch.float64)
    s, r, _ = swarm.radius_edges(pos, 0.5, 10.0, True, method="cells")
    assert edge_set(s, r) == {(0, 1), (1, 0), (2, 3), (3, 2)}
    s, r, _ = swarm.radius_edges(pos, 0.5, 10.0, False, method="cells")
    assert edge_set(s, r) == set()


def test_radius_never_truncates_neighbour_lists():
    # 100 agents all within the radius: each receives from all 99 others (PyG's default caps at 32).
    pos = 5.0 + 0.01 * random_positions(1, 100, 1.0, seed=0)
    for method in ("dense", "cells"):
        s, r, n = swarm.radius_edges(pos, 1.0, 10.0, True, method=method)
        assert int(n) == 100 * 99
        assert torch.bincount(r, minlength=100).tolist() == [99] * 100


def test_radius_excludes_coincident_agents():
    pos = torch.tensor([[[1.0, 1.0], [1.0, 1.0], [1.5, 1.0]]])
    s, r, _ = swarm.radius_edges(pos, 1.0, 10.0, True)
    assert edge_set(s, r) == {(0, 2), (2, 0), (1, 2), (2, 1)}  # 0 < d < r


@pytest.mark.parametrize("torus", [True, False])
@pytest.mark.parametrize("N,k", [(12, 3), (4, 5), (6, 5), (2, 1)])
def test_knn_counts_and_neighbours(torus, N, k):
    W = 10.0
    B = 3
    pos = random_positions(B, N, W, seed=N * 10 + k)
    s, r, n = swarm.knn_edges(pos, k, W, torus)
    kk = min(k, N - 1)
    assert torch.bincount(r, minlength=B * N).tolist() == [kk] * (B * N)
    assert n.tolist() == [N * kk] * B
    d = swarm.pairwise_distances(pos, W, torus)
    for b in range(B):
        for i in range(N):
            got = sorted((s[r == b * N + i] - b * N).tolist())
            order = [j for j in torch.argsort(d[b, i]).tolist() if j != i]
            assert got == sorted(order[:kk])


def test_knn_is_directed():
    # a cluster of 3 and one far agent: the far agent sees the cluster, the cluster ignores it (k = 2)
    pos = torch.tensor([[[1.0, 1.0], [1.2, 1.0], [1.0, 1.2], [5.0, 5.0]]])
    s, r, _ = swarm.knn_edges(pos, 2, 100.0, False)
    edges = edge_set(s, r)
    assert all((3, i) not in edges for i in range(3))
    assert sum(1 for (_, rr) in edges if rr == 3) == 2


def test_full_edges():
    s, r, n = swarm.full_edges(2, 4)
    assert n.tolist() == [12, 12]
    assert edge_set(s, r) == {(b * 4 + j, b * 4 + i) for b in range(2) for i in range(4) for j in range(4) if i != j}


def test_bipartite_edges_follow_culling():
    agents = torch.tensor([[[0.0, 0.0], [5.0, 0.0], [9.0, 0.0]]])
    evaders = torch.tensor([[[1.0, 0.0], [8.0, 0.0]]])
    W = 100.0
    s, r, n = swarm.bipartite_edges(evaders, agents, None, W, False)
    assert edge_set(s, r) == {(m, i) for m in range(2) for i in range(3)}
    s, r, n = swarm.bipartite_edges(evaders, agents, "radius", W, False, radius=2.0)
    assert edge_set(s, r) == {(0, 0), (1, 2)}
    s, r, n = swarm.bipartite_edges(evaders, agents, "knn", W, False, k=1)
    assert edge_set(s, r) == {(0, 0), (1, 1), (1, 2)}  # agent 1: evader 1 (3 away) is nearer than evader 0 (4)
    active = torch.tensor([[False, True]])
    s, r, n = swarm.bipartite_edges(evaders, agents, "knn", W, False, k=1, src_active=active)
    assert edge_set(s, r) == {(1, 0), (1, 1), (1, 2)}
    s, r, n = swarm.bipartite_edges(evaders, agents, None, W, False, src_active=active)
    assert edge_set(s, r) == {(1, 0), (1, 1), (1, 2)} and n.tolist() == [3]


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 120), st.floats(0.05, 6.0), st.booleans(), st.integers(0, 10_000))
def test_radius_paths_agree_property(N, r, torus, seed):
    pos = random_positions(2, N, 10.0, seed=seed, dtype=torch.float32)
    dense = swarm.radius_edges(pos, r, 10.0, torus, method="dense")
    cells = swarm.radius_edges(pos, r, 10.0, torus, method="cells")
    for x, y in zip(dense, cells):
        assert torch.equal(x, y)
    s, rc, _ = dense
    assert edge_set(s, rc) == {(b, a) for a, b in edge_set(s, rc)}


# ---------------------------------------------------------------- kNN on a cell list (ring search)


def brute_force_knn(pos: torch.Tensor, k: int, W: float, torus: bool) -> tuple[np.ndarray, np.ndarray]:
    """Each row of the dense distance matrix sorted by (distance, index), self excluded: ``index, distance``."""
    d = swarm.pairwise_distances(pos, W, torus).numpy()
    B, N, _ = d.shape
    kk = min(k, N - 1)
    masked = d.copy()
    masked[:, np.arange(N), np.arange(N)] = np.inf  # never itself
    j = np.broadcast_to(np.arange(N), d.shape)
    index = np.lexsort((j, masked), axis=-1)[..., :kk]  # by distance, then by index
    return index, np.take_along_axis(d, index, axis=2)


def assert_knn_exact(pos, k, W, torus):
    index, dist = culling_module.knn_neighbors(pos, k, W, torus)
    ref_index, ref_dist = brute_force_knn(pos, k, W, torus)
    assert index.dtype == torch.int64 and index.shape == ref_index.shape
    assert np.array_equal(index.numpy(), ref_index)
    assert np.array_equal(dist.numpy(), ref_dist)  # the dense numbers, bit for bit


@pytest.mark.parametrize("torus", [True, False])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("N,k", [(2, 1), (3, 8), (9, 8), (40, 1), (60, 8), (150, 5)])
def test_knn_cells_equal_brute_force(torus, dtype, N, k):
    pos = random_positions(2, N, 10.0, seed=N + k, dtype=dtype)
    assert_knn_exact(pos, k, 10.0, torus)


@pytest.mark.parametrize("torus", [True, False])
def test_knn_cells_ties_lattice_and_coincident_agents(torus):
    # integer lattice: many exactly equal distances; ties go to the lower index, as in the reference
    g = torch.Generator().manual_seed(3)
    pos = torch.floor(torch.rand(2, 80, 2, generator=g) * 6.0)  # 80 agents on 36 points: coincident agents
    assert_knn_exact(pos, 6, 6.0, torus)
    index, dist = culling_module.knn_neighbors(pos, 6, 6.0, torus)
    assert bool((index != torch.arange(80)[None, :, None]).all())  # never itself, even at distance 0
    assert float(dist[..., 0].min()) == 0.0  # a coincident agent is a neighbour at distance 0


@pytest.mark.parametrize("torus", [True, False])
def test_knn_cells_across_the_seam_and_far_outlier(torus):
    # a cluster in one corner, an outlier in the opposite one: its search grows ring after ring (empty cells)
    W = 100.0
    pos = torch.cat([0.5 + 2.0 * random_positions(1, 200, 1.0, seed=4), torch.tensor([[[60.0, 60.0]]])], dim=1)
    assert_knn_exact(pos, 8, W, torus)
    index, _ = culling_module.knn_neighbors(pos, 1, W, torus)
    seam = torch.tensor([[[0.2, 5.0], [9.9, 5.0], [5.0, 5.0]]], dtype=torch.float64)
    index, dist = culling_module.knn_neighbors(seam, 1, 10.0, torus)
    assert index[0, 0, 0].item() == (1 if torus else 2)  # 0.3 apart through the seam


def test_knn_cells_crowded_agents_refine_the_grid():
    W = 100.0
    spread = random_positions(1, 400, W, seed=5)
    crowded = 50.0 + 0.5 * random_positions(1, 400, 1.0, seed=5)  # all 400 in a 0.5 x 0.5 square
    assert culling_module._knn_grid(crowded, 8, W).n > culling_module._knn_grid(spread, 8, W).n
    assert_knn_exact(crowded, 8, W, True)


def test_knn_cells_on_a_circle_start():
    env = swarm.make("rendezvous", num_envs=1, num_agents=300, world_size=60.0, culling="knn", k=8)
    env.reset(seed=0, start="circle")
    assert_knn_exact(env.positions, 8, 60.0, True)


def test_knn_cells_in_chunks_equal_one_pass(monkeypatch):
    pos = random_positions(2, 200, 16.0, seed=6, dtype=torch.float32)
    whole = culling_module.knn_neighbors(pos, 8, 20.0, True)
    radius_whole = swarm.radius_edges(pos, 1.5, 20.0, True, method="cells")
    monkeypatch.setattr(culling_module, "_MAX_CANDIDATES", 1000)  # many chunks of a few rows
    for x, y in zip(whole, culling_module.knn_neighbors(pos, 8, 20.0, True)):
        assert torch.equal(x, y)
    for x, y in zip(radius_whole, swarm.radius_edges(pos, 1.5, 20.0, True, method="cells")):
        assert torch.equal(x, y)


def test_knn_cells_never_build_all_pairs(monkeypatch):
    pos = random_positions(1, 1000, 100.0, seed=7)
    expected = brute_force_knn(pos, 8, 100.0, True)[0]

    def forbidden(*args, **kwargs):
        raise AssertionError("the cell-list kNN materialized all pairs")

    monkeypatch.setattr(culling_module, "pairwise_distances", forbidden)
    s, r, n = swarm.knn_edges(pos, 8, 100.0, True, method="auto")
    assert np.array_equal((s.view(1, 1000, 8)).numpy(), expected)
    assert torch.equal(r, torch.arange(1000).repeat_interleave(8)) and n.tolist() == [8000]


@pytest.mark.parametrize("torus", [True, False])
def test_knn_edges_cells_and_dense_agree(torus):
    # random float positions have no exactly equal distances: both paths give the same edges in the same order
    pos = random_positions(3, 120, 15.0, seed=8, dtype=torch.float32)
    for k in (1, 4, 8):
        dense = swarm.knn_edges(pos, k, 15.0, torus, method="dense")
        cells = swarm.knn_edges(pos, k, 15.0, torus, method="cells")
        for x, y in zip(dense, cells):
            assert torch.equal(x, y)
    with pytest.raises(ValueError, match="knn method"):
        swarm.knn_edges(pos, 3, 15.0, torus, method="grid")


@pytest.mark.parametrize("torus", [True, False])
def test_radius_cells_radius_beyond_half_the_world(torus):
    # r > W/2: one cell per axis (a torus falls back to the dense path); still exactly the brute force
    pos = random_positions(2, 30, 10.0, seed=9)
    for r in (5.5, 8.0):
        s, rc, _ = swarm.radius_edges(pos, r, 10.0, torus, method="cells")
        assert edge_set(s, rc) == brute_force_radius(pos.numpy(), r, 10.0, torus)


def test_radius_cells_empty_cells_and_crowd():
    # most cells empty, one crowded cell
    pos = torch.cat([50.0 + 0.1 * random_positions(1, 300, 1.0, seed=10), random_positions(1, 20, 100.0, seed=11)], 1)
    for torus in (True, False):
        s, rc, _ = swarm.radius_edges(pos, 3.0, 100.0, torus, method="cells")
        assert edge_set(s, rc) == numpy_radius(pos.numpy(), 3.0, 100.0, torus)


def test_knn_cells_selection_fallback_for_crowded_rows(monkeypatch):
    # the segment-minimum selection (used where padding rows would cost too much) gives the same neighbours
    g = torch.Generator().manual_seed(12)
    pos = torch.floor(torch.rand(2, 70, 2, generator=g, dtype=torch.float64) * 5.0)  # ties and coincident agents
    padded = culling_module.knn_neighbors(pos, 5, 5.0, True)
    monkeypatch.setattr(culling_module, "_MAX_PADDING", 0)
    for x, y in zip(padded, culling_module.knn_neighbors(pos, 5, 5.0, True)):
        assert torch.equal(x, y)
    assert_knn_exact(pos, 5, 5.0, False)
