"""The voronoi evader's exact cell (closed-form polygon) against a per-world reference, the sampled grid, the env."""

from __future__ import annotations

import functools
import itertools
import shutil
import warnings

import pytest
import torch

import swarm
from swarm.evaders import voronoi_cell_centroids


def reference_cell(evader, agents, world_size, torus):
    """Centroid offset (or None for an empty cell) of one evader's Voronoi cell: the evader's square (torus) or
    the world (bordered) clipped by the bisector of every agent image, one half-plane at a time (float64)."""
    ex, ey = evader
    if torus:
        h = world_size / 2
        poly = [(-h, -h), (h, -h), (h, h), (-h, h)]
        shifts = list(itertools.product((-world_size, 0.0, world_size), repeat=2))
    else:
        poly = [(-ex, -ey), (world_size - ex, -ey), (world_size - ex, world_size - ey), (-ex, world_size - ey)]
        shifts = [(0.0, 0.0)]
    for ax, ay in agents:
        dx, dy = ax - ex, ay - ey
        if torus:
            dx -= world_size * round(dx / world_size)
            dy -= world_size * round(dy / world_size)
        for sx, sy in shifts:
            px, py = dx + sx, dy + sy
            c = (px * px + py * py) / 2
            if c == 0:
                return None
            poly = clip(poly, px, py, c)
    area2 = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1]))
    if area2 <= 0:
        return None
    cx = sum((x0 + x1) * (x0 * y1 - x1 * y0) for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1])) / (3 * area2)
    cy = sum((y0 + y1) * (x0 * y1 - x1 * y0) for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1])) / (3 * area2)
    return cx, cy


def clip(poly, nx, ny, c):
    """Sutherland-Hodgman: the part of the convex polygon with ``x nx + y ny <= c``."""
    out = []
    for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1]):
        s0, s1 = x0 * nx + y0 * ny - c, x1 * nx + y1 * ny - c
        if s0 <= 0:
            out.append((x0, y0))
        if (s0 < 0 < s1) or (s1 < 0 < s0):
            t = s0 / (s0 - s1)
            out.append((x0 + t * (x1 - x0), y0 + t * (y1 - y0)))
    return out


def exact_centroids(evaders, agents, world_size, torus, compiled=False):
    offsets = swarm.relative_vectors(agents[:, None, :, :], evaders[:, :, None, :], world_size, torus)
    return voronoi_cell_centroids(evaders, offsets, world_size, torus, compiled)


@pytest.fixture(params=["auto", "walk", "fixed walk", "fixed walk, 3 steps"])
def cell_path(request, monkeypatch):
    """Which code computes the exact cells: the default choice (few rows: halfplane_polygon), always the walk
    (polygon_walk, halfplane_polygon for its unfinished rows), or the compiled path's code run eagerly
    (fixed_walk_cells in place of its torch.compile'd kernel; with 3 steps most rows are unfinished and
    redone by the eager path). Returns the ``compiled`` argument."""
    if request.param == "walk":
        monkeypatch.setattr(swarm.evaders, "_FEW_ELEMENTS", 0)
    if request.param.startswith("fixed walk"):
        steps = 3 if "3 steps" in request.param else swarm.evaders.COMPILED_WALK_STEPS
        kernel = functools.partial(swarm.evaders.fixed_walk_cells, steps=steps)
        monkeypatch.setattr(swarm.evaders, "_COMPILED", {"fixed_walk_cells": kernel})
    return request.param.startswith("fixed walk")


@pytest.mark.parametrize("torus", [True, False])
@pytest.mark.parametrize("num_agents,num_evaders", [(1, 1), (3, 2), (10, 1), (30, 3)])
def test_exact_cell_matches_per_world_reference(torus, num_agents, num_evaders, cell_path):
    g = torch.Generator().manual_seed(num_agents * 7 + num_evaders)
    B, W = 24, 100.0
    evaders = torch.rand(B, num_evaders, 2, generator=g, dtype=torch.float64) * W
    agents = torch.rand(B, num_agents, 2, generator=g, dtype=torch.float64) * W
    agents[0, 0] = evaders[0, 0] + torch.tensor([0.0, 0.4 * W])  # on an axis: parallel to the box
    if num_agents > 1:
        agents[1, 1] = agents[1, 0]  # two agents at one place: identical bisectors
    if not torus:
        agents = agents.clamp(0, W)
    agents[2, -1] = evaders[2, 0]  # an agent on the evader: an empty cell
    centroid, nonempty = exact_centroids(evaders, agents, W, torus, cell_path)
    for b in range(B):
        for m in range(num_evaders):
            ref = reference_cell(evaders[b, m].tolist(), agents[b].tolist(), W, torus)
            assert bool(nonempty[b, m]) == (ref is not None)
            assert centroid[b, m].tolist() == pytest.approx(ref if ref is not None else [0.0, 0.0], abs=1e-6)


def test_exact_cell_float32_close_to_float64():
    g = torch.Generator().manual_seed(3)
    evaders, agents = torch.rand(256, 1, 2, generator=g) * 100, torch.rand(256, 10, 2, generator=g) * 100
    c32, _ = exact_centroids(evaders, agents, 100.0, True)
    c64, _ = exact_centroids(evaders.double(), agents.double(), 100.0, True)
    assert (c32.double() - c64).abs().max().item() < 1e-3


def test_sampled_grid_converges_to_exact_cell():
    # the old G x G grid estimates the same centroid: its error shrinks with G
    g = torch.Generator().manual_seed(5)
    evaders, agents = torch.rand(200, 1, 2, generator=g) * 100, torch.rand(200, 10, 2, generator=g) * 100
    exact = swarm.voronoi_directions(evaders, agents, 100.0, True, grid=None)
    err = {G: (swarm.voronoi_directions(evaders, agents, 100.0, True, grid=G) - exact).norm(dim=-1) for G in (32, 256)}
    assert err[32].median() < 0.5 and err[32].max() < 3.0
    assert err[256].median() < err[32].median() / 10 and err[256].max() < 0.3


def test_exact_cell_of_one_agent_is_a_strip():
    # one agent 10 left of the evader on a torus: the cell is the strip -5 < q_x < 45, centroid offset (20, 0)
    d = swarm.voronoi_directions(torch.tensor([[[50.0, 50.0]]]), torch.tensor([[[40.0, 50.0]]]), 100.0, True, grid=None)
    assert d[0, 0].tolist() == pytest.approx([20.0, 0.0], abs=1e-4)


def test_agent_on_the_evader_means_an_empty_cell():
    evaders = torch.tensor([[[50.0, 50.0]]])
    agents = torch.tensor([[[50.0, 50.0], [40.0, 50.0]]])
    _, nonempty = exact_centroids(evaders, agents, 100.0, True)
    assert not nonempty.any()
    flee = swarm.voronoi_directions(evaders, agents, 100.0, True, grid=None)
    assert torch.equal(flee, torch.zeros(1, 1, 2))  # flee from an agent at distance 0: no way


def test_env_uses_the_sampled_cell_by_default_and_the_exact_one_on_request():
    def run(**options):
        env = swarm.make("pursuit", num_envs=8, num_agents=6, seed=0, **options)
        env.reset(seed=0)
        g = torch.Generator().manual_seed(1)
        for _ in range(5):
            before_e, before_a = env.evader_positions.clone(), env.positions.clone()
            env.step(torch.rand(8, 6, 2, generator=g) * 2 - 1)
            step = swarm.voronoi_directions(before_e, before_a, 100.0, True, grid=options.get("voronoi_grid", 32))
            length = step.norm(dim=-1, keepdim=True)
            expected = swarm.wrap(before_e + step * (length.clamp(max=2.0) / length.clamp(min=1e-12)), 100.0, True)
            moved = env.elapsed > 0  # worlds that were reset this step start anew
            assert torch.equal(env.evader_positions[moved], expected[moved])
        return env.evader_positions

    assert not torch.equal(run(), run(voronoi_grid=None))
    assert swarm.make("pursuit").config.voronoi_grid == 32
    with pytest.raises(swarm.ConfigError, match="voronoi_grid"):
        swarm.make("pursuit", voronoi_grid=1)


def _lines(points, dtype=torch.float64):
    """[L, R] columns of sites (list of [L, 2] point lists, one per row) plus the box |q_x|, |q_y| <= 50."""
    box = [(100.0, 0.0), (-100.0, 0.0), (0.0, 100.0), (0.0, -100.0)]
    p = torch.tensor([list(row) + box for row in points], dtype=dtype)  # [R, L, 2]
    return p[..., 0].T.contiguous(), p[..., 1].T.contiguous()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_polygon_walk_equals_halfplane_polygon(dtype):
    # random sites, plus degenerate rows: identical sites, a site parallel to the box, three concurrent bisectors
    g = torch.Generator().manual_seed(11)
    rows = [((torch.rand(8, 2, generator=g, dtype=torch.float64) - 0.5) * 90).tolist() for _ in range(60)]
    rows.append([[10.0, 5.0], [10.0, 5.0], [-20.0, 3.0], [4.0, -30.0], [0.0, 40.0], [-7.0, -7.0], [30, 30], [1, 1]])
    rows.append([[0.0, 20.0], [0.0, -20.0], [20.0, 0.0], [-20.0, 0.0], [0.0, 60.0], [30, 0], [-30, 0], [0, -30]])
    rows.append([[20.0, 0.0], [20.0, 20.0], [20.0, -20.0], [-20.0, 0.0], [0.0, 20.0], [0, -20], [-20, 20], [5, 5]])
    px, py = _lines(rows, dtype)
    c0, a0, vx, vy = swarm.evaders.halfplane_polygon(px, py, 200.0)
    c1, a1, reach, unfinished = swarm.evaders.polygon_walk(px, py, 200.0)
    assert not unfinished.any()
    tol, rtol = (1e-9, 1e-12) if dtype == torch.float64 else (2e-3, 1e-5)
    assert torch.allclose(c1, c0, atol=tol, rtol=0) and torch.allclose(a1, a0, rtol=rtol, atol=0)
    # reach: the farthest vertex (the walk may only overestimate it)
    assert (reach >= (vx * vx + vy * vy).amax(0) * (1 - 1e-6)).all()
    # capped at 3 edges, most rows are unfinished; the finished ones agree
    c3, a3, _, unfinished3 = swarm.evaders.polygon_walk(px, py, 200.0, max_steps=3)
    assert unfinished3.any()
    done = ~unfinished3
    assert torch.allclose(c3[done], c0[done], atol=tol, rtol=0)


@pytest.mark.parametrize("torus", [True, False])
def test_exact_cell_of_large_cells_and_many_agents(torus, cell_path):
    # few agents (the cell reaches across the torus border: the second level) and many (the nearest-sites level)
    for num_agents, seed in ((2, 1), (4, 2), (40, 3)):
        g = torch.Generator().manual_seed(seed)
        evaders = torch.rand(16, 1, 2, generator=g, dtype=torch.float64) * 100
        agents = torch.rand(16, num_agents, 2, generator=g, dtype=torch.float64) * 100
        centroid, nonempty = exact_centroids(evaders, agents, 100.0, torus, cell_path)
        for b in range(16):
            ref = reference_cell(evaders[b, 0].tolist(), agents[b].tolist(), 100.0, torus)
            assert bool(nonempty[b, 0]) and centroid[b, 0].tolist() == pytest.approx(ref, abs=1e-6)


@pytest.mark.parametrize("torus", [True, False])
def test_sampled_cell_equals_the_plain_grid_test_bit_for_bit(torus):
    # the chunked float-mask code against the plain [B, N, G, G] test with a bool mask (the original formulation)
    g = torch.Generator().manual_seed(7)
    B, N, M, G, W = 40, 10, 2, 32, 100.0
    evaders, agents = torch.rand(B, M, 2, generator=g) * W, torch.rand(B, N, 2, generator=g) * W
    axis = swarm.evaders.voronoi_grid(G, W, torch.device("cpu"), torch.float32)

    def offsets(points):
        ox = swarm.minimum_image(axis[None, None, :] - points[..., 0:1], W, torus)
        return ox, swarm.minimum_image(axis[None, None, :] - points[..., 1:2], W, torus)

    (ax, ay), (ex, ey) = offsets(agents), offsets(evaders)
    agent_d2 = (ay[:, :, :, None] ** 2 + ax[:, :, None, :] ** 2).amin(1)  # [B, G, G]
    cell = (ey[:, :, :, None] ** 2 + ex[:, :, None, :] ** 2) < agent_d2[:, None]  # [B, M, G, G] bool
    rows, cols = cell.sum(3, dtype=torch.float32), cell.sum(2, dtype=torch.float32)
    count = rows.sum(-1)
    expected = torch.stack([(cols * ex).sum(-1), (rows * ey).sum(-1)], dim=-1) / count.clamp(min=1.0)[..., None]
    centroid, nonempty = swarm.evaders._grid_centroids(evaders, agents, W, torus, axis)
    assert torch.equal(centroid, expected) and torch.equal(nonempty, count > 0)


def test_compile_evader_falls_back_to_the_eager_cell_with_one_warning(monkeypatch):
    def broken(*args):
        raise RuntimeError("no C++ compiler\nmore detail")

    monkeypatch.setattr(swarm.evaders, "_COMPILED", {"fixed_walk_cells": broken})
    g = torch.Generator().manual_seed(2)
    evaders, agents = torch.rand(8, 1, 2, generator=g) * 100, torch.rand(8, 10, 2, generator=g) * 100
    with pytest.warns(RuntimeWarning, match="compile_evader: .*RuntimeError: no C\\+\\+ compiler\\); using the eager"):
        first = exact_centroids(evaders, agents, 100.0, True, compiled=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once only
        second = exact_centroids(evaders, agents, 100.0, True, compiled=True)
    eager = exact_centroids(evaders, agents, 100.0, True)
    assert all(torch.equal(a, b) and torch.equal(a, c) for a, b, c in zip(first, second, eager))


def test_compile_evader_needs_the_exact_voronoi_cell():
    assert not swarm.make("pursuit").config.compile_evader
    for options in ({}, {"voronoi_grid": 32}, {"evader_policy": "ridge", "voronoi_grid": None}):
        with pytest.raises(swarm.ConfigError, match="compile_evader"):
            swarm.make("pursuit", compile_evader=True, **options)
    with pytest.raises(swarm.ConfigError, match="compile_evader"):
        swarm.make("pursuit", compile_evader=1, voronoi_grid=None)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None, reason="inductor needs a C++ compiler")
def test_compiled_evader_moves_as_the_eager_exact_cell():
    # the real torch.compile (about a minute on CPU): the same evader steps up to float rounding
    def run(**options):
        env = swarm.make("pursuit", num_envs=16, num_agents=10, seed=0, voronoi_grid=None, **options)
        env.reset(seed=0)
        g = torch.Generator().manual_seed(1)
        for _ in range(3):
            env.step(torch.rand(16, 10, 2, generator=g) * 2 - 1)
        return env.evader_positions

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no fallback
        compiled = run(compile_evader=True)
    assert torch.allclose(compiled, run(), atol=1e-3, rtol=0)


def test_voronoi_grid_exact_is_the_exact_cell_spelled_for_toml():
    # TOML (configs, --set) has no None: voronoi_grid = "exact" is the same env as voronoi_grid = None
    def run(grid):
        env = swarm.make("pursuit", num_envs=8, num_agents=6, seed=0, voronoi_grid=grid)
        env.reset(seed=0)
        g = torch.Generator().manual_seed(1)
        for _ in range(4):
            env.step(torch.rand(8, 6, 2, generator=g) * 2 - 1)
        return env.evader_positions

    assert torch.equal(run("exact"), run(None))
    assert swarm.make("pursuit", voronoi_grid="exact", compile_evader=True).config.grid_points is None
    assert swarm.make("pursuit").config.grid_points == 32
    for bad in ("none", "32", True):
        with pytest.raises(swarm.ConfigError, match="voronoi_grid"):
            swarm.make("pursuit", voronoi_grid=bad)
