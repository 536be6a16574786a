"""The voronoi evader's exact cell (closed-form polygon) against a per-world reference, the sampled grid, the env."""

from __future__ import annotations

import itertools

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


def exact_centroids(evaders, agents, world_size, torus):
    offsets = swarm.relative_vectors(agents[:, None, :, :], evaders[:, :, None, :], world_size, torus)
    return voronoi_cell_centroids(evaders, offsets, world_size, torus)


@pytest.mark.parametrize("torus", [True, False])
@pytest.mark.parametrize("num_agents,num_evaders", [(1, 1), (3, 2), (10, 1), (30, 3)])
def test_exact_cell_matches_per_world_reference(torus, num_agents, num_evaders):
    g = torch.Generator().manual_seed(num_agents * 7 + num_evaders)
    B, W = 24, 100.0
    evaders = torch.rand(B, num_evaders, 2, generator=g, dtype=torch.float64) * W
    agents = torch.rand(B, num_agents, 2, generator=g, dtype=torch.float64) * W
    agents[0, 0] = evaders[0, 0] + torch.tensor([0.0, 0.4 * W])  # on an axis: parallel to the box
    if num_agents > 1:
        agents[1, 1] = agents[1, 0]  # two agents at one place: identical bisectors
    if not torus:
        agents = agents.clamp(0, W)
    centroid, nonempty = exact_centroids(evaders, agents, W, torus)
    for b in range(B):
        for m in range(num_evaders):
            ref = reference_cell(evaders[b, m].tolist(), agents[b].tolist(), W, torus)
            assert bool(nonempty[b, m]) == (ref is not None)
            assert centroid[b, m].tolist() == pytest.approx(ref, abs=1e-6)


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
