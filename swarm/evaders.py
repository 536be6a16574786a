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
      :func:`halfplane_polygon`): vectorized over worlds and evaders, ``O(B M (N + L^2))`` with about
      ``L = 14`` lines for 10 agents.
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
from typing import Optional

import torch
from torch import Tensor

from .geometry import minimum_image, relative_vectors, vector_norm, wrap

__all__ = [
    "RIDGE_MAX_VISIBLE",
    "bisector_interval",
    "halfplane_polygon",
    "linear_step",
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


# The exact cell is built in levels: first from the nearest _CELL_AGENTS agents with one image each (their
# minimum images); rows where that is not provably the whole cell are redone with twice the agents and
# more periodic images per agent (1 -> 2 -> 4 -> 9), until every image is used (see voronoi_cell_centroids).
_CELL_AGENTS = 12
_IMAGE_LEVELS = (1, 2, 4, 9)
# Per-agent image shifts (units of W, times the signs of the agent's offset) nearest first, for |p_x| >= |p_y|:
# the minimum image, across the x border, across the y border, across both, then the 5 farther ones.
_IMAGE_SHIFTS_X = [0.0, -1.0, 0.0, -1.0, 1.0, 0.0, 1.0, -1.0, 1.0]
_IMAGE_SHIFTS_Y = [0.0, 0.0, -1.0, -1.0, 0.0, 1.0, -1.0, 1.0, 1.0]
_CELL_CHUNK_ELEMENTS = 1 << 21  # L^2 x rows per halfplane_polygon call, to bound its temporaries


def voronoi_cell_centroids(
    evader_positions: Tensor, agent_offsets: Tensor, world_size: float, torus: bool
) -> tuple[Tensor, Tensor]:
    """Exact Voronoi cells of the evaders against the agents: centroid offsets ``[B, M, 2]``, ``[B, M]`` non-empty.

    ``evader_positions [B, M, 2]``; ``agent_offsets [B, M, N, 2]``: minimum-image vectors from each
    evader to each agent. The cell of an evader (the points closer to it than to every agent) is the
    convex polygon ``{q : q . p <= |p|^2 / 2}`` over the agents' offsets ``p`` (on a torus, their 9
    periodic images: a point of the evader's square ``[-W/2, W/2]^2`` is nearest to one of them), cut to
    that square (torus) or to the world (bordered: the walls bound it). Its area centroid is computed in
    closed form by :func:`halfplane_polygon`, in the dtype of the offsets.

    Levels keep the work small: the polygon of the nearest ``a`` agents with ``i`` images each (first
    ``a = _CELL_AGENTS``, ``i = 1``) is the cell when every unused image is at least twice as far from the
    evader as the polygon's farthest vertex, or cuts none of its vertices; rows where neither holds are
    redone with ``2 a`` agents and the next image count of ``_IMAGE_LEVELS``, up to all. Empty cell (an
    agent exactly on the evader): non-empty False, centroid 0.
    """
    B, M, _ = evader_positions.shape
    N = agent_offsets.shape[2]
    R = B * M
    p = agent_offsets.reshape(R, N, 2)
    d2 = p[..., 0] * p[..., 0] + p[..., 1] * p[..., 1]  # [R, N]
    empty = d2.amin(-1) <= 0
    if torus:
        images = _torus_images(p, world_size)  # [R, N, 9, 2], nearest first per agent
        box = p.new_full((R, 4), 0.5 * world_size)
        image_levels: tuple[int, ...] = _IMAGE_LEVELS
    else:
        images = p[:, :, None, :]
        e = evader_positions.reshape(R, 2)
        box = torch.stack([world_size - e[:, 0], e[:, 0], world_size - e[:, 1], e[:, 1]], dim=1)
        image_levels = (1,)
    centroid = p.new_zeros(R, 2)
    area = p.new_zeros(R)
    rows = (~empty).nonzero().squeeze(1)
    agents, level = min(N, _CELL_AGENTS), 0
    while rows.numel() > 0:
        n_images = image_levels[level]
        final = agents == N and level == len(image_levels) - 1
        c, a, exact = _cells_at_level(images[rows], d2[rows], box[rows], agents, n_images, final, world_size)
        centroid.index_copy_(0, rows, c)
        area.index_copy_(0, rows, a)
        rows = rows[~exact]
        agents, level = min(N, 2 * agents), min(level + 1, len(image_levels) - 1)
    nonempty = ~empty & (area > 0)
    return centroid.reshape(B, M, 2), nonempty.reshape(B, M)


def _torus_images(p: Tensor, world_size: float) -> Tensor:
    """``[R, N, 9, 2]`` periodic images of the minimum-image offsets ``p [R, N, 2]``, each agent's nearest first.

    Ranks 0-3 (minimum image, across the nearer border, across the other, across both) are the 4 nearest
    images, in order; the image across the x border is nearer than the one across the y border iff
    ``|p_x| >= |p_y|``. Images of rank >= 1 are at least ``W / 2`` away, of rank >= 2 (and 3) at least
    ``W / sqrt(2)``, of rank >= 4 at least ``W``.
    """
    px, py = p[..., 0:1], p[..., 1:2]  # [R, N, 1]
    sx = torch.copysign(torch.ones_like(px), px) * world_size
    sy = torch.copysign(torch.ones_like(py), py) * world_size
    kx = torch.tensor(_IMAGE_SHIFTS_X, dtype=p.dtype, device=p.device)
    ky = torch.tensor(_IMAGE_SHIFTS_Y, dtype=p.dtype, device=p.device)
    # where |p_y| > |p_x| ranks 1 and 2 swap: blend the two shift tables with a 0/1 weight (no bool ops)
    swap = (py.abs() - px.abs()).sign_().clamp_(min=0.0)  # [R, N, 1]
    order = [0, 2, 1] + list(range(3, 9))
    kx_swapped, ky_swapped = kx[order], ky[order]
    ix = torch.addcmul(kx, swap, kx_swapped - kx)  # [R, N, 9]
    iy = torch.addcmul(ky, swap, ky_swapped - ky)
    return torch.stack([torch.addcmul(px, ix, sx), torch.addcmul(py, iy, sy)], dim=-1)


def _image_bound(rank: int, world_size: float) -> float:
    """Lower bound on the distance of an agent's images of rank >= ``rank`` (see :func:`_torus_images`)."""
    return {
        0: 0.0,
        1: 0.5 * world_size,
        2: world_size / math.sqrt(2.0),
        3: world_size / math.sqrt(2.0),
        4: world_size,
    }.get(rank, math.inf)


def _cells_at_level(
    images: Tensor, d2: Tensor, box: Tensor, agents: int, n_images: int, final: bool, world_size: float
) -> tuple[Tensor, Tensor, Tensor]:
    """Centroids ``[R, 2]``, areas ``[R]`` of the cells bounded by ``n_images`` images of the ``agents`` nearest
    agents (``images [R, N, I, 2]``, ``d2 [R, N]`` their squared minimum-image distances) and the
    ``box [R, 4]``, and ``[R]`` whether that is provably the cell of all images (always when ``final``).

    An unused image cannot cut the polygon when it is at least twice as far as the farthest vertex:
    the other agents' images are at least as far as the next agent, the used agents' images of rank
    ``>= 4`` at least ``W`` (:func:`_image_bound`); their images of rank ``n_images .. 3`` are tested
    against the vertices where their bound is not enough.
    """
    R, N, ranks, _ = images.shape
    if agents < N:
        near_d2, near = torch.topk(d2, agents + 1, dim=-1, largest=False, sorted=True)
        images = torch.gather(images, 1, near[:, :agents, None, None].expand(R, agents, ranks, 2))
        far_enough = near_d2[:, agents]
    else:
        far_enough = d2.new_full((R,), math.inf)
    sites = images[:, :, :n_images].reshape(R, agents * n_images, 2)
    L = sites.shape[1] + 4
    chunk = max(1, _CELL_CHUNK_ELEMENTS // (L * L))
    parts = [_cell_polygon(sites[lo : lo + chunk], box[lo : lo + chunk], world_size) for lo in range(0, R, chunk)]
    centroid, area, vx, vy = (torch.cat(t, dim=int(k >= 2)) for k, t in enumerate(zip(*parts)))
    if final:
        return centroid, area, torch.ones(R, dtype=torch.bool, device=images.device)
    reach = 4.0 * (vx * vx + vy * vy).amax(0)  # [R] (twice the farthest vertex)^2
    far_enough = torch.minimum(far_enough, far_enough.new_full((), _image_bound(max(n_images, 4), world_size) ** 2))
    exact = far_enough >= reach
    near_ranks = slice(n_images, max(n_images, min(ranks, 4)))
    if near_ranks.stop > near_ranks.start:
        rows = (exact & (reach > _image_bound(n_images, world_size) ** 2)).nonzero().squeeze(1)
        if rows.numel() > 0:  # test these images of these rows against their vertices: [L, S, rows]
            test = images[rows, :, near_ranks].reshape(rows.numel(), -1, 2)
            length = torch.sqrt(test[..., 0] * test[..., 0] + test[..., 1] * test[..., 1]).T  # [S, rows]
            ux, uy = test[..., 0].T / length, test[..., 1].T / length
            cut = torch.mul(vx[:, None, rows], ux[None]).addcmul_(vy[:, None, rows], uy[None]).sub_(0.5 * length)
            exact[rows] = cut.flatten(0, 1).amax(0) <= _tolerance(world_size, images.dtype)
    return centroid, area, exact


def _tolerance(world_size: float, dtype: torch.dtype) -> float:
    """Slack of the vertex tests (world units): a few hundred roundings of W."""
    return 256.0 * torch.finfo(dtype).eps * world_size


def _cell_polygon(sites: Tensor, box: Tensor, world_size: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`halfplane_polygon` of the bisectors of ``sites [R, S, 2]`` (offsets from the evader, non-zero) and
    the box ``q_x <= b0, -q_x <= b1, q_y <= b2, -q_y <= b3`` (``box [R, 4]``)."""
    # A box side at distance b is the bisector of the point 2 b n; b = 0 (an evader on a wall) would make
    # that point the origin: keep it a hair (1e-6 W) outside.
    b = 2.0 * box.clamp(min=1e-6 * world_size).T  # [4, R]
    zeros = torch.zeros_like(b[0])
    px = torch.cat([sites[..., 0].T, torch.stack([b[0], -b[1], zeros, zeros])])
    py = torch.cat([sites[..., 1].T, torch.stack([zeros, zeros, b[2], -b[3]])])
    return halfplane_polygon(px, py, 2.0 * world_size)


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
) -> Tensor:
    """``[B, M, 2]`` displacement toward each evader's Voronoi-cell centroid (see the module docstring).

    ``evader_positions [B, M, 2]``, ``agent_positions [B, N, 2]``. ``grid=G`` (default 32) or ``axis``
    (precomputed :func:`voronoi_grid` values): the cell sampled on a ``G x G`` grid; ``grid=None`` and no
    ``axis``: the exact cell (:func:`voronoi_cell_centroids`). Returns the vector from the evader to its cell
    centroid (world units), or, for an empty cell, a unit vector away from the nearest agent scaled by
    ``W`` (so the caller's step cap makes it a full-speed flight). ``agent_offsets [B, M, N, 2]``:
    the minimum-image vectors from each evader to each agent, when the caller has them already.
    """
    B, M, _ = evader_positions.shape
    if agent_offsets is None:
        agent_offsets = relative_vectors(
            agent_positions[:, None, :, :], evader_positions[:, :, None, :], world_size, torus
        )
    if axis is None and grid is not None:
        axis = voronoi_grid(grid, world_size, evader_positions.device, evader_positions.dtype)
    if axis is None:
        centroid, nonempty = voronoi_cell_centroids(evader_positions, agent_offsets, world_size, torus)
    else:
        centroid, nonempty = _grid_centroids(evader_positions, agent_positions, world_size, torus, axis)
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
    cell = torch.empty(chunk, M, G, G, dtype=torch.bool, device=evader_positions.device)
    for lo in range(0, B, chunk):
        hi = min(B, lo + chunk)
        c = hi - lo
        # squared distance of grid point (gy, gx) to agent n: [c, N, G, G] -> min over agents [c, G, G]
        torch.add(ay2[lo:hi, :, :, None], ax2[lo:hi, :, None, :], out=d2[:c])
        torch.amin(d2[:c], dim=1, out=agent_d2[:c])
        torch.add(ey2[lo:hi, :, :, None], ex2[lo:hi, :, None, :], out=ev_d2[:c])  # [c, M, G, G]
        torch.lt(ev_d2[:c], agent_d2[:c, None], out=cell[:c])  # the evader's sampled cell
        rows = cell[:c].sum(dim=3, dtype=evader_positions.dtype)  # [c, M, G] cell points per gy
        cols = cell[:c].sum(dim=2, dtype=evader_positions.dtype)  # [c, M, G] cell points per gx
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
