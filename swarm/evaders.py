"""Scripted evader policies for pursuit (they are part of the environment and never learn).

All are batched over worlds and evaders: evaders ``[B, M, 2]``, agents ``[B, N, 2]``.

``linear``
    Straight motion at constant speed along a heading drawn uniformly at (re)spawn. On a torus the
    evader wraps; in a bordered world it bounces (the position is mirrored at the wall and the
    heading component normal to it flips). See :func:`linear_step`.

``voronoi`` (after Zhou et al. 2016, "Cooperative pursuit with Voronoi partitions")
    The evader wants its Voronoi cell (the points closer to it than to any agent) to stay large: it
    moves toward its cell's centroid (on a torus: the evader position plus the centroid's minimum-image
    offset), at full speed, or exactly onto the centroid when it is closer than one step (no jitter).
    The cell uses the torus metric on a torus; in a bordered world the walls bound it (as ma_envs'
    mirrored points do). Two ways to get the centroid:

    * exact (``grid=None``, the env's ``voronoi_grid=None``): the cell is the convex polygon cut
      by the agents' bisectors (on a torus, those of their periodic images) from the evader's square /
      the world, and its area centroid is computed in closed form (:func:`voronoi_cell_centroids`,
      :func:`polygon_walk`: the cell's edges are walked one by one, all cells in step, and each edge's
      segment is cut by every line): vectorized over worlds and evaders, ``O(B M L E)`` for ``L`` lines
      (34 for 10 agents on a torus: 3 images each and the square) and ``E`` edges (about 7). Its cost is the
      number of small tensor operations (the walk is sequential per cell), so for a few hundred cells or fewer
      :func:`halfplane_polygon` (``O(L^2)`` per cell, in fewer operations) is used instead; the env's
      ``compile_evader`` runs the walk as one kernel built by ``torch.compile`` (:func:`fixed_walk_cells`).
    * sampled (``grid=G``, the env's ``voronoi_grid=G``, default 32): a fixed
      ``G x G`` grid of points (cell centres of a G x G partition of the world) is labelled with its
      nearest agent and the centroid is the mean offset of the grid points closer to the evader than to
      every agent. Cost ``O(B G^2 (N + M))``. It estimates the exact centroid: for 10 random agents the
      median difference is 0.25 (G = 32) and 0.007 (G = 256) world units at W = 100.

    Why the centroid: it is the Lloyd / coverage step that Zhou et al.'s analysis builds on; moving
    there pushes the evader away from close agents (whose side of the cell is short) and toward open
    space, and it is smooth in the agents' positions. ma_envs uses the ridge with the nearest pursuer
    only; the centroid uses the whole cell, so it also reacts to pursuers coming from several sides.
    Fallback: when the cell is empty (exact: an agent exactly on the evader; sampled: no grid point in
    the cell, an agent within about one grid spacing) the evader flees straight away from its nearest
    agent. Agents only (not other evaders) define the cell, and the evader sees every agent (no
    observation radius).

``ridge`` (ma_envs' evader, Huettenrauch et al. 2019; Ruede et al. 2021 train against it)
    The evader sees the agents within its observation radius (at most the 10 nearest; on a torus in
    ma_envs' 2W tiling, :func:`ridge_sites`), takes its Voronoi cell among them and moves away from its
    nearest agent along the cell's ridge with it (a simplification of Zhou et al.'s area gradient): away
    from the agent and turned toward the ridge's longer side, at full speed; it stands still when it sees
    no agent. Only the one ridge is needed, so it costs ``O(B M N)`` (:func:`ridge_directions`,
    :func:`bisector_interval`).
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Optional

import torch
from torch import Tensor

from .geometry import minimum_image, relative_vectors, vector_norm, wrap

__all__ = [
    "COMPILED_WALK_STEPS",
    "RIDGE_MAX_VISIBLE",
    "bisector_interval",
    "fixed_walk_cells",
    "halfplane_polygon",
    "linear_step",
    "polygon_walk",
    "polygon_walk_fixed",
    "ridge_directions",
    "ridge_sites",
    "voronoi_cell_centroids",
    "voronoi_directions",
    "voronoi_grid",
]

_VORONOI_CHUNK_ELEMENTS = 1 << 20


def linear_step(
    positions: Tensor, headings: Tensor, speed: float, world_size: float, torus: bool
) -> tuple[Tensor, Tensor]:
    """Move ``positions [B, M, 2]`` by ``speed`` along unit ``headings [B, M, 2]``.

    Returns new ``(positions, headings)``: wrapped on a torus; in a bordered world reflected at
    the walls with the matching heading component negated (``speed < W`` assumed).
    """
    p = positions + speed * headings
    if torus:
        return wrap(p, world_size, True), headings
    low, high = p < 0, p > world_size
    p = torch.where(low, -p, p)
    p = torch.where(high, 2.0 * world_size - p, p)
    h = torch.where(low | high, -headings, headings)
    return p.clamp(0.0, world_size), h


def voronoi_grid(grid: int, world_size: float, device: torch.device, dtype: torch.dtype) -> Tensor:
    """``[G]`` sample coordinates along one axis: centres of ``G`` equal slices of ``[0, W]``."""
    return (torch.arange(grid, device=device, dtype=dtype) + 0.5) * (world_size / grid)


# The exact cell is built in two levels: first from a few sites (torus with 3 N <= _CELL_SITES: the agents' minimum
# images and their images across one border; else the nearest _CELL_SITES sites); rows where that is not provably
# the whole cell (an unused site could cut it) are redone with every site (see voronoi_cell_centroids).
# polygon_walk follows up to _WALK_STEPS edges; cells with more (about 3 % of those of 10 random agents), and all
# rows when they are few (rows x L^2 <= _FEW_ELEMENTS: a few hundred rows of 34 lines, where the walk's per-operation
# overhead costs more than halfplane_polygon's L^2 arithmetic), get halfplane_polygon.
_CELL_SITES = 30
_WALK_STEPS = 9  # at B = 1024, N = 10, 8 and 10 steps measured 4-28 % slower per evader step (docs/swarm.md)
_FEW_ELEMENTS = 1 << 17
_CELL_CHUNK_ELEMENTS = 1 << 20  # L^2 x rows per halfplane_polygon call


def voronoi_cell_centroids(
    evader_positions: Tensor, agent_offsets: Tensor, world_size: float, torus: bool, compiled: bool = False
) -> tuple[Tensor, Tensor]:
    """Exact Voronoi cells of the evaders against the agents: centroid offsets ``[B, M, 2]``, ``[B, M]`` non-empty.

    ``evader_positions [B, M, 2]``; ``agent_offsets [B, M, N, 2]``: minimum-image vectors from each
    evader to each agent. The cell of an evader (the points closer to it than to every agent) is the
    convex polygon ``{q : q . p <= |p|^2 / 2}`` over the agents' offsets ``p`` (on a torus, their periodic
    images: a point ``q`` of the evader's square ``[-W/2, W/2]^2`` is nearest to one of the 4 images
    ``(p_x or p_x - sign(p_x) W, p_y or p_y - sign(p_y) W)``), cut to that square (torus) or to the world
    (bordered: the walls bound it). Its area centroid is computed in closed form by :func:`polygon_walk`
    (the per-edge formula of :func:`halfplane_polygon`, but only along the cell's own edges; cells of many
    edges by :func:`halfplane_polygon` itself), in the dtype of the offsets.

    Two levels keep the work small: the polygon of a few sites (torus, ``3 N <= 30``: the minimum images and
    the images across one border; else the nearest 30 sites, agents' images on a torus, agents in a
    bordered world) is the cell when the nearest unused site is at least twice as far from the evader as
    the polygon's farthest vertex (it cannot cut it); rows where that fails (about 1 % with 10 random
    agents) are redone with every site. Empty cell (an agent exactly on the evader): non-empty False,
    centroid 0.

    ``compiled=True`` (torus with ``N <= 10`` or bordered with ``N <= 40``; else ignored): the cells are
    computed from every site by one kernel built by ``torch.compile`` (:func:`fixed_walk_cells`: a fixed number
    of walk steps, every row), and the rows it leaves unfinished are redone by the eager path: the same cells up
    to float rounding. The first call compiles it (about a minute on CPU; a second shape compiles once more, a
    shape-generic kernel). Where compiling fails (no C++ compiler for inductor, say), it warns once and stays
    eager.
    """
    B, M, _ = evader_positions.shape
    N = agent_offsets.shape[2]
    R = B * M
    p = agent_offsets.reshape(R, N, 2)
    d2 = p[..., 0] * p[..., 0] + p[..., 1] * p[..., 1]  # [R, N]
    empty = d2.amin(-1) <= 0
    if torus:
        box = p.new_full((R, 4), 0.5 * world_size)
    else:
        e = evader_positions.reshape(R, 2)
        box = torch.stack([world_size - e[:, 0], e[:, 0], world_size - e[:, 1], e[:, 1]], dim=1)
    if compiled and (4 * N if torus else N) <= _COMPILED_SITES:
        cells = _compiled_cells(p, box, world_size, torus)
        if cells is not None:
            return _finish_compiled(cells, p, box, empty, world_size, torus, B, M)
    centroid = p.new_zeros(R, 2)
    area = p.new_zeros(R)
    rows: Optional[Tensor] = None
    if bool(empty.any()):
        rows = (~empty).nonzero().squeeze(1)
        p, d2, box = p[rows], d2[rows], box[rows]
    if p.shape[0] > 0:
        c, a = _exact_cells(p, d2, box, world_size, torus)
        if rows is None:
            centroid, area = c, a
        else:
            centroid.index_copy_(0, rows, c)
            area.index_copy_(0, rows, a)
    nonempty = ~empty & (area > 0)
    return centroid.reshape(B, M, 2), nonempty.reshape(B, M)


def _torus_images(p: Tensor, world_size: float) -> Tensor:
    """``[R, K, 4, 2]``: the minimum-image offsets ``p [R, K, 2]`` (image 0) and their images across the x border
    (1), the y border (2) and both (3), each border the one nearer to the image; images 1 and 2 are at least
    ``W / 2`` from the origin, image 3 at least ``W / sqrt(2)``."""
    px, py = p[..., 0], p[..., 1]  # [R, K]
    w = p.new_tensor(world_size)
    mx = px - torch.copysign(w, px)
    my = py - torch.copysign(w, py)
    return torch.stack([torch.stack([px, mx, px, mx], dim=-1), torch.stack([py, py, my, my], dim=-1)], dim=-1)


def _exact_cells(p: Tensor, d2: Tensor, box: Tensor, world_size: float, torus: bool) -> tuple[Tensor, Tensor]:
    """Centroids ``[R, 2]`` and areas ``[R]`` of the cells of ``p [R, N, 2]`` (non-zero minimum-image offsets,
    ``d2 [R, N]`` their squared lengths) in the ``box [R, 4]`` (see :func:`voronoi_cell_centroids`)."""
    R, N, _ = p.shape
    if torus and 3 * N <= _CELL_SITES:
        # the minimum images and those across one border, no selection needed: the cell unless the nearest image
        # across both borders (at least W / sqrt(2) away) is closer than twice the farthest vertex
        images = _torus_images(p, world_size)  # [R, N, 4, 2]
        centroid, area, reach = _cell_polygon(images[:, :, :3].reshape(R, 3 * N, 2), box, world_size)
        corner = images[:, :, 3]
        far_enough = (corner[..., 0] * corner[..., 0] + corner[..., 1] * corner[..., 1]).amin(-1)
        redo = (far_enough < 4.0 * reach).nonzero().squeeze(1)
        if redo.numel() > 0:
            c, a, _ = _cell_polygon(images[redo].reshape(redo.numel(), 4 * N, 2), box[redo], world_size)
            centroid.index_copy_(0, redo, c)
            area.index_copy_(0, redo, a)
        return centroid, area
    if torus:  # every image that can be the nearest to a point of the evader's square
        p = _torus_images(p, world_size).reshape(R, -1, 2)
        d2 = p[..., 0] * p[..., 0] + p[..., 1] * p[..., 1]
    S = p.shape[1]
    used = min(S, _CELL_SITES)
    if used == S:
        centroid, area, _ = _cell_polygon(p, box, world_size)
        return centroid, area
    near_d2, near = torch.topk(d2, used + 1, dim=-1, largest=False, sorted=True)
    sites = torch.gather(p, 1, near[:, :used, None].expand(R, used, 2))
    centroid, area, reach = _cell_polygon(sites, box, world_size)
    # an unused site cannot cut the polygon when it is at least twice as far as the farthest vertex
    redo = (near_d2[:, used] < 4.0 * reach).nonzero().squeeze(1)
    if redo.numel() > 0:
        c, a, _ = _cell_polygon(p[redo], box[redo], world_size)
        centroid.index_copy_(0, redo, c)
        area.index_copy_(0, redo, a)
    return centroid, area


#: Walk steps of the compiled cells (:func:`fixed_walk_cells`): the cells of 10 random agents on a torus have 3 to 13
#: edges (about 0.1 % more than 11); rows with more are finished by the eager path.
COMPILED_WALK_STEPS = 13
#: Sites the compiled cells take at most (torus: 4 images per agent, N <= 10; bordered: N <= 40); more stay eager.
_COMPILED_SITES = 40
_COMPILED: dict[str, Any] = {}


def fixed_walk_cells(
    p: Tensor, box: Tensor, world_size: float, torus: bool, steps: int = COMPILED_WALK_STEPS
) -> tuple[Tensor, Tensor, Tensor]:
    """The exact cells of :func:`voronoi_cell_centroids` in one level, written for ``torch.compile``: centroids
    ``[R, 2]``, areas ``[R]`` and ``[R]`` whether the row is unfinished (more than ``steps`` edges: the caller
    redoes it).

    ``p [R, N, 2]``: the minimum-image offsets (rows with a zero offset give garbage; the caller masks them),
    ``box [R, 4]``. Every site at once, no second level: on a torus all 4 images of each agent
    (:func:`_torus_images`), bordered the agents. The walk is :func:`polygon_walk_fixed`."""
    R, N, _ = p.shape
    sites = _torus_images(p, world_size).reshape(R, 4 * N, 2) if torus else p
    px, py = _cell_lines(sites, box, world_size)
    centroid, area, _, unfinished = polygon_walk_fixed(px, py, 2.0 * world_size, steps)
    return centroid, area, unfinished


def polygon_walk_fixed(px: Tensor, py: Tensor, bound: float, steps: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`polygon_walk` with ``max_steps = steps`` written for ``torch.compile``: the same walk and returns
    (centroid ``[R, 2]``, area ``[R]``, reach ``[R]``, unfinished ``[R]``), equal up to float rounding (the
    triangles are summed step by step).

    Every step walks every row (no data-dependent stop), and the walked line's values are picked by one-hot
    sums over the lines instead of gathers: the compiled kernel then reads each ``[L, R]`` operand in place
    (a gather of the walked line inside the fused loop is repeated for every line). In eager mode this is
    slower than :func:`polygon_walk`."""
    L, R = px.shape
    dtype, device = px.dtype, px.device
    tiny = torch.finfo(dtype).tiny
    d2 = px * px + py * py  # [L, R]
    index = torch.arange(L, device=device, dtype=dtype)[:, None]
    kf = torch.add(index, torch.sign(d2 - d2.amin(0)), alpha=-2.0 * L).amax(0)  # the nearest line
    unwalked = torch.ones(L, R, dtype=dtype, device=device)
    active = torch.ones(R, dtype=dtype, device=device)
    area = torch.zeros(R, dtype=dtype, device=device)
    sum_x, sum_y, reach = torch.zeros_like(area), torch.zeros_like(area), torch.zeros_like(area)
    for _ in range(steps):
        side = torch.sign(kf - index)  # [L, R]: sign(k - j)
        onehot = 1.0 - side * side  # j == k
        pxk, pyk = (px * onehot).sum(0), (py * onehot).sum(0)
        d2k = pxk * pxk + pyk * pyk  # as d2 (the same operations)
        limk = bound / d2k.sqrt()
        # as in polygon_walk (separate multiplies and adds)
        cross = (py * (2.0 * pxk) - px * (2.0 * pyk)) + side * tiny
        rhs = (d2 + onehot) - (px * pxk + py * pyk)
        ratio = torch.maximum(torch.minimum(rhs / cross, limk), -limk)
        shifted = torch.addcmul(ratio, torch.sign(cross), limk, value=-4.0)
        low = shifted.amin(0)
        big = 4.0 * limk
        upper = low + big
        lower = shifted.amax(0) - big
        triangle = 0.25 * d2k * ((upper - lower).clamp(min=0.0) * active)
        mid = lower + upper  # start + end = p + (t_lo + t_hi) tau
        area = area + triangle
        sum_x = sum_x + triangle * torch.addcmul(pxk, mid, pyk, value=-1.0)
        sum_y = sum_y + triangle * torch.addcmul(pyk, mid, pxk)
        reach = torch.maximum(reach, torch.addcmul(0.25 * d2k, d2k, upper * upper) * active)
        kf = torch.add(index, torch.sign(shifted - low), alpha=-2.0 * L).amax(0)  # the line that ends the edge
        unwalked = unwalked * (1.0 - onehot)
        ahead = torch.sign(kf - index)
        active = active * (unwalked * (1.0 - ahead * ahead)).sum(0)
    reach = reach * (1.0 + 1024.0 * torch.finfo(dtype).eps)
    scale = 1.0 / (3.0 * area.clamp(min=tiny))
    return torch.stack([sum_x * scale, sum_y * scale], dim=-1), area, reach, active > 0


def _compiled_cells(p: Tensor, box: Tensor, world_size: float, torus: bool) -> Optional[tuple[Tensor, Tensor, Tensor]]:
    """:func:`fixed_walk_cells` through ``torch.compile`` (compiled on the first call: static shapes first, a
    shape-generic kernel on a second shape), or None where compiling failed (then once a warning, and the eager
    path from there on)."""
    if "failed" in _COMPILED:
        return None
    fn = _COMPILED.get("fixed_walk_cells")
    if fn is None:
        fn = _COMPILED["fixed_walk_cells"] = torch.compile(fixed_walk_cells)
    try:
        return fn(p, box, world_size, torus)
    except Exception as error:  # inductor raises many kinds (no compiler, a failed build, an unsupported op)
        _COMPILED["failed"] = True
        warnings.warn(
            f"compile_evader: torch.compile of the exact Voronoi cell failed ({type(error).__name__}: "
            f"{str(error).strip().splitlines()[0] if str(error).strip() else ''}); using the eager exact cell",
            RuntimeWarning,
            stacklevel=3,
        )
        return None


def _finish_compiled(
    cells: tuple[Tensor, Tensor, Tensor],
    p: Tensor,
    box: Tensor,
    empty: Tensor,
    world_size: float,
    torus: bool,
    B: int,
    M: int,
) -> tuple[Tensor, Tensor]:
    """Centroids ``[B, M, 2]`` and non-empty ``[B, M]`` from the compiled cells: the rows it left unfinished (and
    that are not empty) redone with every site by :func:`_cell_polygon`; empty rows get centroid 0."""
    centroid, area, redo = cells
    rows = (redo & ~empty).nonzero().squeeze(1)
    if rows.numel() > 0:
        R, N, _ = p.shape
        sites = _torus_images(p[rows], world_size).reshape(rows.numel(), 4 * N, 2) if torus else p[rows]
        c, a, _ = _cell_polygon(sites, box[rows], world_size)
        centroid, area = centroid.index_copy(0, rows, c), area.index_copy(0, rows, a)
    nonempty = ~empty & (area > 0)
    centroid = torch.where(nonempty[:, None], centroid, torch.zeros_like(centroid))
    return centroid.reshape(B, M, 2), nonempty.reshape(B, M)


def _cell_lines(sites: Tensor, box: Tensor, world_size: float) -> tuple[Tensor, Tensor]:
    """``px, py [S + 4, R]``: the points whose bisectors bound the cell: ``sites [R, S, 2]`` (offsets from the
    evader, non-zero) and the box ``q_x <= b0, -q_x <= b1, q_y <= b2, -q_y <= b3`` (``box [R, 4]``)."""
    # A box side at distance b is the bisector of the point 2 b n; b = 0 (an evader on a wall) would make
    # that point the origin: keep it a hair (1e-6 W) outside.
    b = 2.0 * box.clamp(min=1e-6 * world_size).T  # [4, R]
    zeros = torch.zeros_like(b[0])
    px = torch.cat([sites[..., 0].T, torch.stack([b[0], -b[1], zeros, zeros])])
    py = torch.cat([sites[..., 1].T, torch.stack([zeros, zeros, b[2], -b[3]])])
    return px, py


def _cell_polygon(sites: Tensor, box: Tensor, world_size: float) -> tuple[Tensor, Tensor, Tensor]:
    """Centroid ``[R, 2]``, area ``[R]`` and squared farthest-vertex distance ``[R]`` (an upper bound) of the
    polygon of the bisectors of ``sites [R, S, 2]`` (offsets from the evader, non-zero) and the box
    ``q_x <= b0, -q_x <= b1, q_y <= b2, -q_y <= b3`` (``box [R, 4]``, :func:`_cell_lines`): :func:`polygon_walk`
    for up to ``_WALK_STEPS`` edges, :func:`halfplane_polygon` for the rows with more (all rows when they are few:
    ``R L^2 <= _FEW_ELEMENTS``)."""
    px, py = _cell_lines(sites, box, world_size)
    L, R = px.shape
    if R * L * L > _FEW_ELEMENTS:
        centroid, area, reach, unfinished = polygon_walk(px, py, 2.0 * world_size, _WALK_STEPS)
        rows: Optional[Tensor] = unfinished.nonzero().squeeze(1)
    else:
        centroid, area, reach = px.new_empty(R, 2), px.new_empty(R), px.new_empty(R)
        rows = None
    n = R if rows is None else rows.numel()
    chunk = max(1, _CELL_CHUNK_ELEMENTS // (L * L))  # rows per halfplane_polygon call, to bound its temporaries
    inflate = 1.0 + 1024.0 * torch.finfo(px.dtype).eps
    for lo in range(0, n, chunk):
        part = torch.arange(lo, min(n, lo + chunk), device=px.device) if rows is None else rows[lo : lo + chunk]
        c, a, vx, vy = halfplane_polygon(px[:, part], py[:, part], 2.0 * world_size)
        centroid.index_copy_(0, part, c)
        area.index_copy_(0, part, a)
        reach.index_copy_(0, part, (vx * vx + vy * vy).amax(0).mul_(inflate))
    return centroid, area, reach


def polygon_walk(
    px: Tensor, py: Tensor, bound: float, max_steps: Optional[int] = None
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`halfplane_polygon` by walking along the polygon's edges: centroid ``[R, 2]``, area ``[R]`` and the
    squared distance ``[R]`` of the farthest vertex from the origin (or more, never less), and ``[R]`` whether
    the row is unfinished (it has more than ``max_steps`` edges, default all L: then none is; its values are
    partial).

    ``px, py [L, R]``: R polygons ``{q : q . p_k <= |p_k|^2 / 2}`` as in :func:`halfplane_polygon` (non-zero
    points, bounded, within ``bound``). The walk starts on the bisector of the nearest point (its midpoint
    ``p / 2`` is on the boundary, so it is an edge) and goes counter-clockwise: on edge ``k`` it bounds the
    segment ``p_k / 2 + t tau_k`` by every other line as :func:`halfplane_polygon` does, adds the triangle
    (origin, segment), and moves on to the line that ends the segment (of several, the last: of identical
    bisectors the one of higher index carries the start of the shared segment), until that line was walked
    already. Cost ``O(L)`` per edge and row instead of ``O(L^2)``; all rows walk in step.

    With both kinds of bound clamped to ``[-limit, limit]`` (``limit = bound / |p_k|``), the upper bounds
    (``2 p_j . tau_k > 0``) shifted by ``-4 limit`` and the lower ones by ``+4 limit`` (parallel lines: not
    shifted, inside the clamp), the segment's end is the minimum of the shifted values plus ``4 limit`` and its
    start the maximum minus ``4 limit``: one pass over the lines for both.
    """
    L, R = px.shape
    dtype, device = px.dtype, px.device
    tiny = torch.finfo(dtype).tiny
    d2 = px * px + py * py  # [L, R]
    limit = bound / d2.sqrt()  # |t| of a point within `bound`, per bisector [L, R]
    # what the walk needs of the walked line of each row, in one index_select: [6, L R]
    table = torch.stack([px, py, 2.0 * px, 2.0 * py, limit, -limit]).view(6, L * R)
    # j as a column, [L, R] (contiguous: a broadcast [L, 1] operand is several times slower on CPU):
    # amax(j - 2 L sign(x - min x)) is the last index of the minimum of x >= min x
    index = torch.arange(L, device=device, dtype=dtype)[:, None].expand(L, R).contiguous()
    cols = torch.arange(R, device=device, dtype=dtype)
    kf = torch.add(index, torch.sign(d2 - d2.amin(0)), alpha=-2.0 * L).amax(0)  # the nearest line
    flat = torch.add(cols, kf, alpha=float(R)).long()
    unwalked = torch.ones(L * R, dtype=dtype, device=device)
    active = torch.ones(R, dtype=dtype, device=device)
    side = torch.empty(L, R, dtype=dtype, device=device)  # sign(k - j) of the walked line k
    diagonal = torch.empty(L, R, dtype=dtype, device=device)  # j == k
    # per step: the walked line (flat index), whether the row was still walking, the end points' t
    flats, actives, lows, highs = [], [], [], []
    for step in range(L if max_steps is None else min(L, max_steps)):
        pxk, pyk, px2k, py2k, limk, neg_limk = table.index_select(1, flat)
        # 2 p_j . tau_k gets +-tiny for j < k / j > k (exactly parallel bisectors, see halfplane_polygon) and the
        # diagonal a right-hand side of 1 (computed from k: gathering the columns of [L, L] tables is slower)
        torch.sub(kf, index, out=side)
        torch.eq(side, 0.0, out=diagonal)
        torch.sign(side, out=side)
        # the operations of halfplane_polygon, for line k against every line j (separate multiplies and adds)
        cross = torch.mul(py, px2k).sub_(torch.mul(px, py2k)).add_(side, alpha=tiny)
        rhs = torch.add(d2, diagonal).sub_(torch.mul(px, pxk).add_(torch.mul(py, pyk)))
        ratio = torch.maximum(torch.minimum(rhs.div_(cross), limk), neg_limk)
        shifted = torch.addcmul(ratio, torch.sign(cross), limk, value=-4.0)
        low = shifted.amin(0)
        flats.append(flat)
        actives.append(active.clone())
        lows.append(low)
        highs.append(shifted.amax(0))
        torch.sign(torch.sub(shifted, low, out=side), out=side)
        kf = torch.add(index, side, alpha=-2.0 * L).amax(0)  # the line that ends the edge
        unwalked.index_fill_(0, flat, 0.0)
        flat = torch.add(cols, kf, alpha=float(R)).long()
        active.mul_(unwalked.index_select(0, flat))
        if step >= 2 and not bool(active.any()):
            break
    # the edges' triangles, all steps at once: [S, R]
    S = len(flats)
    walked = torch.stack(flats).view(-1)
    pxk, pyk, d2k, limk = torch.stack([px, py, d2, limit]).view(4, L * R).index_select(1, walked).view(4, S, R)
    big = 4.0 * limk
    upper = torch.stack(lows).add_(big)
    lower = torch.stack(highs).sub_(big)
    length = (upper - lower).clamp_(min=0.0).mul_(torch.stack(actives))
    triangle = 0.25 * d2k * length
    mid = lower + upper  # start + end = p + (t_lo + t_hi) tau
    area = triangle.sum(0)
    sum_x = (triangle * torch.addcmul(pxk, mid, pyk, value=-1.0)).sum(0)
    sum_y = (triangle * torch.addcmul(pyk, mid, pxk)).sum(0)
    # |p / 2 + t tau|^2 = |p|^2 (1/4 + t^2) at the end of each line walked (an end of a real edge)
    # (inflated by 1024 roundings: the shifted bounds round, and the callers need an upper bound)
    reach = torch.addcmul(0.25 * d2k, d2k, upper * upper).amax(0).mul_(1.0 + 1024.0 * torch.finfo(dtype).eps)
    scale = 1.0 / (3.0 * area.clamp(min=tiny))
    return torch.stack([sum_x * scale, sum_y * scale], dim=-1), area, reach, active > 0


def halfplane_polygon(px: Tensor, py: Tensor, bound: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Centroid ``[R, 2]``, area ``[R]``, vertices ``vx, vy [L, R]`` of R polygons ``{q : q . p_k <= |p_k|^2 / 2}``.

    Polygon ``r`` is column ``r`` of the non-zero points ``(px, py) [L, R]``: the points closer to the
    origin than to every ``p_k``, which must be bounded and within ``bound`` of the origin. Closed form, no
    sort: the bisector of ``p_k`` carries the segment ``p_k / 2 + t tau_k`` (``tau_k`` = ``p_k`` turned by +90
    degrees) for the ``t`` that the other constraints leave, ``t (p_j . tau_k) <= (|p_j|^2 - p_j . p_k) / 2``;
    the polygon is the union of the triangles (origin, segment), of area ``|p_k|^2 (t_hi - t_lo) / 4`` and
    centroid ``(A_k + B_k) / 3``. Identical points give exactly ``p_j . tau_k = 0`` and a zero right-hand
    side; exactly parallel bisectors get ``p_j . tau_k = +-tiny`` (antisymmetric in ``j, k``), so the inner one
    of two hides the outer and identical ones split their segment. ``(vx, vy)[k]``: the end point of
    bisector ``k``'s segment (every vertex ends one), the origin where it has none.

    Only arithmetic and reductions over the line axis, with the rows contiguous: on CPU, comparisons,
    masked writes and reductions over short inner axes are several times slower.
    """
    L, R = px.shape
    dtype, device = px.dtype, px.device
    tiny = torch.finfo(dtype).tiny
    d2 = px * px + py * py  # [L, R]
    # [j, k, R]: constraint j along bisector k, t (2 p_j . tau_k) <= |p_j|^2 - p_j . p_k. Separate multiplies
    # and adds (no fused multiply-add), so that identical points give exactly 0 on both sides. The
    # diagonal gets a right-hand side of 1 (and p_k . tau_k ~ 0): a huge ratio, clamped, that bounds nothing.
    diagonal = torch.eye(L, dtype=dtype, device=device)[:, :, None]
    rhs = (d2[:, None] + diagonal).sub_(torch.mul(px[:, None], px[None]).add_(torch.mul(py[:, None], py[None])))
    px2, py2 = 2.0 * px, 2.0 * py
    cross = torch.mul(py[:, None], px2[None]).sub_(torch.mul(px[:, None], py2[None]))  # 2 p_j . tau_k
    antisymmetric = (
        torch.ones(L, L, dtype=dtype, device=device)
        .triu(1)
        .sub_(torch.ones(L, L, dtype=dtype, device=device).tril(-1))
        .mul_(tiny)
    )
    cross.add_(antisymmetric[:, :, None])
    limit = bound / d2.sqrt()  # |t| of a point within `bound`, per bisector [L, R]
    ratio = rhs.div_(cross)
    ratio = torch.maximum(torch.minimum(ratio, limit[None]), -limit[None])
    side = torch.sign(cross)  # +1: an upper bound on t, -1: a lower bound, 0: none (the diagonal)
    big = 4.0 * limit[None]
    upper = torch.addcmul(ratio, 1.0 - side, big).amin(0)  # [k, R]
    lower = torch.addcmul(ratio, 1.0 + side, big, value=-1.0).amax(0)
    length = (upper - lower).clamp_(min=0.0)
    tx, ty = -py, px
    triangle = 0.25 * d2 * length
    area = triangle.sum(0)
    mid = lower + upper  # start + end = p + (t_lo + t_hi) tau
    scale = 1.0 / (3.0 * area.clamp(min=tiny))
    centroid = torch.stack(
        [(triangle * (px + mid * tx)).sum(0) * scale, (triangle * (py + mid * ty)).sum(0) * scale], dim=-1
    )
    present = torch.sign(length)
    vx = (0.5 * px + upper * tx) * present
    vy = (0.5 * py + upper * ty) * present
    return centroid, area, vx, vy


def voronoi_directions(
    evader_positions: Tensor,
    agent_positions: Tensor,
    world_size: float,
    torus: bool,
    grid: Optional[int] = 32,
    axis: Optional[Tensor] = None,
    agent_offsets: Optional[Tensor] = None,
    compiled: bool = False,
) -> Tensor:
    """``[B, M, 2]`` displacement toward each evader's Voronoi-cell centroid (see the module docstring).

    ``evader_positions [B, M, 2]``, ``agent_positions [B, N, 2]``. ``grid=G`` (default 32) or ``axis``
    (precomputed :func:`voronoi_grid` values): the cell sampled on a ``G x G`` grid; ``grid=None`` and no
    ``axis``: the exact cell (:func:`voronoi_cell_centroids`). Returns the vector from the evader to its cell
    centroid (world units), or, for an empty cell, a unit vector away from the nearest agent scaled by
    ``W`` (so the caller's step cap makes it a full-speed flight). ``agent_offsets [B, M, N, 2]``:
    the minimum-image vectors from each evader to each agent, when the caller has them already. ``compiled``:
    the exact cell through ``torch.compile`` (see :func:`voronoi_cell_centroids`).
    """
    B, M, _ = evader_positions.shape
    if agent_offsets is None:
        agent_offsets = relative_vectors(
            agent_positions[:, None, :, :], evader_positions[:, :, None, :], world_size, torus
        )
    if axis is None and grid is not None:
        axis = voronoi_grid(grid, world_size, evader_positions.device, evader_positions.dtype)
    if axis is None:
        centroid, nonempty = voronoi_cell_centroids(evader_positions, agent_offsets, world_size, torus, compiled)
    else:
        centroid, nonempty = _grid_centroids(evader_positions, agent_positions, world_size, torus, axis)
    if bool(nonempty.all()):
        return centroid
    # Fallback: flee from the nearest agent (minimum_image is odd, so -offset is exactly evader - agent).
    away = -agent_offsets
    nearest = vector_norm(away).argmin(dim=-1)  # [B, M]
    flee = torch.gather(away, 2, nearest[..., None, None].expand(B, M, 1, 2)).squeeze(2)
    flee = flee / flee.norm(dim=-1, keepdim=True).clamp(min=1e-12) * world_size
    return torch.where(nonempty[..., None], centroid, flee)


def _grid_centroids(
    evader_positions: Tensor, agent_positions: Tensor, world_size: float, torus: bool, axis: Tensor
) -> tuple[Tensor, Tensor]:
    """Centroid offsets ``[B, M, 2]`` of the cells sampled on the ``axis x axis`` grid, and ``[B, M]`` whether
    any grid point fell in the cell."""
    B, M, _ = evader_positions.shape
    G = axis.shape[0]

    # Per-axis offsets, separable: [B, K, G] for K points (agents or evaders), K = N or M.
    def axis_offsets(points: Tensor) -> tuple[Tensor, Tensor]:
        ox = minimum_image(axis[None, None, :] - points[..., 0:1], world_size, torus)
        oy = minimum_image(axis[None, None, :] - points[..., 1:2], world_size, torus)
        return ox, oy

    ax, ay = axis_offsets(agent_positions)  # [B, N, G]
    ex, ey = axis_offsets(evader_positions)  # [B, M, G]
    ax2, ay2, ex2, ey2 = ax * ax, ay * ay, ex * ex, ey * ey
    N = agent_positions.shape[1]
    count = evader_positions.new_empty(B, M)
    sum_x = evader_positions.new_empty(B, M)
    sum_y = evader_positions.new_empty(B, M)
    # The [B, N, G, G] squared distances are the bulk of the work: process them in chunks of worlds
    # small enough (about 2^20 elements, 4 MB in float32) to stay in cache. A loop over world chunks, not worlds.
    chunk = min(B, max(1, _VORONOI_CHUNK_ELEMENTS // max(1, (N + M) * G * G)))
    # scratch buffers reused by every chunk (no large allocation per chunk)
    d2 = evader_positions.new_empty(chunk, N, G, G)
    agent_d2 = evader_positions.new_empty(chunk, G, G)
    ev_d2 = evader_positions.new_empty(chunk, M, G, G)
    # the cell as 0/1 floats: comparisons into a float output and float sums are several times faster than
    # bool ones on CPU, and the counts (integers) are exact in any order, so the numbers are the same
    cell = evader_positions.new_empty(chunk, M, G, G)
    for lo in range(0, B, chunk):
        hi = min(B, lo + chunk)
        c = hi - lo
        # squared distance of grid point (gy, gx) to agent n: [c, N, G, G] -> min over agents [c, G, G]
        torch.add(ay2[lo:hi, :, :, None], ax2[lo:hi, :, None, :], out=d2[:c])
        torch.amin(d2[:c], dim=1, out=agent_d2[:c])
        torch.add(ey2[lo:hi, :, :, None], ex2[lo:hi, :, None, :], out=ev_d2[:c])  # [c, M, G, G]
        torch.lt(ev_d2[:c], agent_d2[:c, None], out=cell[:c])  # the evader's sampled cell
        rows = cell[:c].sum(dim=3)  # [c, M, G] cell points per gy
        cols = cell[:c].sum(dim=2)  # [c, M, G] cell points per gx
        count[lo:hi] = rows.sum(-1)
        # sum over the cell of the x (y) offsets: the offsets only depend on gx (gy)
        sum_x[lo:hi] = (cols * ex[lo:hi]).sum(-1)
        sum_y[lo:hi] = (rows * ey[lo:hi]).sum(-1)
    centroid = torch.stack([sum_x, sum_y], dim=-1) / count.clamp(min=1.0)[..., None]  # offset [B, M, 2]
    return centroid, count > 0


# ----------------------------------------------------------------------------- the ridge evader (ma_envs)

#: The ridge evader uses at most this many visible agent sites (ma_envs: the 10 nearest).
RIDGE_MAX_VISIBLE = 10


def ridge_sites(
    evader_positions: Tensor, agent_positions: Tensor, world_size: float, torus: bool
) -> tuple[Tensor, Tensor]:
    """Offsets ``[B, M, S, 2]`` from each evader to the agent sites of its cell, and the box ``[B, M, 4]`` around it.

    Torus, ma_envs' tiling: the world is tiled into the box ``[0, 2W]^2``; every agent has its 4 images
    ``p + (0 | W, 0 | W)`` there (``S = 4 N``; image ``s`` of agent ``n`` is site ``s N + n``, shifts in the
    order (0, 0), (W, 0), (0, W), (W, W)) and the evader its one image in ``[W/2, 3W/2]^2`` (shifted by ``W``
    along each axis where it is below ``W/2``), so each agent's minimum image is among the sites. Bordered:
    the agents themselves (``S = N``) in the world. ``box``: the distances from the evader (image) to the
    box's walls ``(x_max - e_x, e_x - x_min, y_max - e_y, e_y - y_min)``; the cell is cut by them, as ma_envs'
    points mirrored across the walls do. Plain differences (no minimum image).
    """
    B, N, _ = agent_positions.shape
    if torus:
        W = world_size
        e = evader_positions + W * (evader_positions < 0.5 * W).to(evader_positions.dtype)
        shifts = agent_positions.new_tensor([[0.0, 0.0], [W, 0.0], [0.0, W], [W, W]])  # [4, 2]
        sites = (agent_positions[:, None, :, :] + shifts[None, :, None, :]).reshape(B, 4 * N, 2)
        extent = 2.0 * W
    else:
        e, sites, extent = evader_positions, agent_positions, world_size
    offsets = sites[:, None, :, :] - e[:, :, None, :]
    ex, ey = e[..., 0], e[..., 1]
    box = torch.stack([extent - ex, ex, extent - ey, ey], dim=-1)
    return offsets, box


def bisector_interval(p: Tensor, q: Tensor, use: Tensor, box: Tensor, world_size: float) -> tuple[Tensor, Tensor]:
    """``t_lo, t_hi [...]``: the segment ``p / 2 + t tau`` (``tau`` = ``p`` turned by +90 degrees) of the bisector
    of the origin and ``p [..., 2]`` that lies in the cell ``{x : |x| <= |x - q_j|}`` of the origin.

    ``q [..., K, 2]`` the other sites, those with ``use [..., K]`` False ignored; ``box [..., 4]`` the walls
    ``x <= b0, -x <= b1, y <= b2, -y <= b3`` (each the bisector of the point ``2 b n``, as in
    :func:`halfplane_polygon`), which bound the segment on both sides. Site ``j`` limits ``t`` by
    ``t (2 q_j . tau) <= |q_j|^2 - q_j . p``: an upper bound where ``q_j . tau > 0``, a lower one where ``< 0``,
    none where the bisectors are parallel. When ``p`` is the nearest site, ``t_lo <= 0 <= t_hi`` (the midpoint
    ``p / 2`` is on the cell's boundary).
    """
    b = 2.0 * box.clamp(min=1e-6 * world_size)  # an evader on a wall: keep that wall a hair outside
    zeros = torch.zeros_like(b[..., 0])
    walls = torch.stack(
        [
            torch.stack([b[..., 0], zeros], -1),
            torch.stack([-b[..., 1], zeros], -1),
            torch.stack([zeros, b[..., 2]], -1),
            torch.stack([zeros, -b[..., 3]], -1),
        ],
        dim=-2,
    )  # [..., 4, 2]
    lines = torch.cat([q, walls], dim=-2)  # [..., K + 4, 2]
    use = torch.cat([use, use.new_ones(use.shape[:-1] + (4,))], dim=-1)
    qx, qy = lines[..., 0], lines[..., 1]
    px, py = p[..., 0:1], p[..., 1:2]
    cross = 2.0 * (qx * -py + qy * px)  # 2 q . tau
    rhs = qx * qx + qy * qy - (qx * px + qy * py)
    ratio = rhs / torch.where(cross == 0, torch.ones_like(cross), cross)
    inf = torch.full_like(ratio, math.inf)
    t_hi = torch.where(use & (cross > 0), ratio, inf).amin(-1)
    t_lo = torch.where(use & (cross < 0), ratio, -inf).amax(-1)
    return t_lo, t_hi


def ridge_directions(
    evader_positions: Tensor,
    agent_positions: Tensor,
    world_size: float,
    torus: bool,
    obs_radius: float = math.inf,
    max_visible: int = RIDGE_MAX_VISIBLE,
) -> Tensor:
    """``[B, M, 2]`` unit directions of ma_envs' Voronoi evader (zero where it sees no agent).

    ``evader_positions [B, M, 2]``, ``agent_positions [B, N, 2]``. Each evader looks at the agent sites of
    :func:`ridge_sites` (torus: ma_envs' 2W tiling, 4 images per agent) within ``obs_radius`` (``d < r``),
    keeps the ``max_visible`` nearest, and takes its Voronoi cell among them (cut by the tiling box /
    the world's walls). Its nearest site ``p`` (the first of ties) shares the ridge ``p / 2 + t tau``,
    ``t in [t_lo, t_hi]`` (:func:`bisector_interval`) with it, of length ``L = (t_hi - t_lo) |p|``; with
    ``xi = p``, ``eta_h = xi / |xi|``, ``eta_v`` = ``eta_h`` turned by +90 degrees, ``l = -t_lo |p|`` (from the
    ridge's ``-eta_v`` end to the midpoint, where the segment evader -> pursuer crosses it),
    ``alpha_h = -L / 2`` and ``alpha_v = (l^2 - (L - l)^2) / (2 |xi|)``, the direction is
    ``u = (alpha_h eta_h - alpha_v eta_v) / sqrt(alpha_h^2 + alpha_v^2)``, which equals
    ``(-eta_h + s eta_v) / sqrt(1 + s^2)`` with ``s = t_lo + t_hi``: away from the pursuer, turned toward the
    ridge's longer side (that form also covers ``L = 0``, where ma_envs divides by zero). When the nearest site
    is not within ``obs_radius`` (no agent visible) or sits exactly on the evader, the direction is zero:
    the evader stands still. Cost ``O(B M S)``.
    """
    offsets, box = ridge_sites(evader_positions, agent_positions, world_size, torus)
    B, M, S, _ = offsets.shape
    d = vector_norm(offsets)  # [B, M, S]
    nearest = d.argmin(dim=-1)  # [B, M], the first of equally near sites
    p = torch.gather(offsets, 2, nearest[..., None, None].expand(B, M, 1, 2)).squeeze(2)  # [B, M, 2]
    length = vector_norm(p)
    seen = (length < obs_radius) & (length > 0)
    K = min(max_visible, S)
    near_d, near = torch.topk(d.masked_fill(d >= obs_radius, math.inf), K, dim=-1, largest=False)
    q = torch.gather(offsets, 2, near[..., None].expand(B, M, K, 2))  # [B, M, K, 2]
    use = torch.isfinite(near_d) & (near != nearest[..., None])
    t_lo, t_hi = bisector_interval(p, q, use, box, world_size)
    s = (t_lo + t_hi)[..., None]
    eta_h = p / length.clamp(min=torch.finfo(p.dtype).tiny)[..., None]
    eta_v = torch.stack([-eta_h[..., 1], eta_h[..., 0]], dim=-1)
    u = (s * eta_v - eta_h) / torch.sqrt(1.0 + s * s)
    return torch.where(seen[..., None], u, torch.zeros_like(u))
