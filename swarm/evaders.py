"""Scripted evader policies for pursuit (they are part of the environment and never learn).

Both are batched over worlds and evaders: evaders ``[B, M, 2]``, agents ``[B, N, 2]``.

``linear``
    Straight motion at constant speed along a heading drawn uniformly at (re)spawn. On a torus the
    evader wraps; in a bordered world it bounces (the position is mirrored at the wall and the
    heading component normal to it flips). See :func:`linear_step`.

``voronoi`` (after Zhou et al. 2016, "Cooperative pursuit with Voronoi partitions")
    The evader wants its Voronoi cell (the points closer to it than to any agent) to stay large.
    Exact Voronoi diagrams do not vectorize well, so the cell is *sampled*: a fixed ``G x G`` grid
    of points (cell centres of a G x G partition of the world) is labelled with its nearest agent;
    the evader's cell is the set of grid points closer to the evader than to every agent (torus
    metric on a torus; in a bordered world the grid covers only the world, so the walls bound the
    cell, as ma_envs' mirrored points do). The evader moves toward its cell's centroid (on a torus:
    the evader position plus the mean minimum-image offset of its cell points), at full speed, or
    exactly onto the centroid when it is closer than one step (no jitter around it).

    Why the centroid: it is the Lloyd / coverage step that Zhou et al.'s analysis builds on; moving
    there pushes the evader away from close agents (whose side of the cell is short) and toward open
    space, and it is smooth in the agents' positions. ma_envs uses the ridge with the nearest pursuer
    only; the centroid uses the whole cell, so it also reacts to pursuers coming from several sides.
    Fallback: when no grid point falls in the cell (an agent is within about one grid spacing), the
    evader flees straight away from its nearest agent. Agents only (not other evaders) define the
    cell, and the evader sees every agent (no observation radius). Cost ``O(B G^2 (N + M))``.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from .geometry import minimum_image, relative_vectors, vector_norm, wrap

__all__ = ["linear_step", "voronoi_directions", "voronoi_grid"]

_VORONOI_CHUNK_ELEMENTS = 1 << 20


def linear_step(positions: Tensor, headings: Tensor, speed: float, world_size: float,
                torus: bool) -> tuple[Tensor, Tensor]:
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


def voronoi_directions(
    evader_positions: Tensor,
    agent_positions: Tensor,
    world_size: float,
    torus: bool,
    grid: int = 32,
    axis: Optional[Tensor] = None,
) -> Tensor:
    """``[B, M, 2]`` displacement toward each evader's sampled Voronoi-cell centroid (see module docstring).

    ``evader_positions [B, M, 2]``, ``agent_positions [B, N, 2]``. Returns the vector from the
    evader to its cell centroid (world units), or, for an empty sampled cell, a unit vector away
    from the nearest agent scaled by ``W`` (so the caller's step cap makes it a full-speed flight).
    ``axis``: precomputed :func:`voronoi_grid` values.
    """
    B, M, _ = evader_positions.shape
    if axis is None:
        axis = voronoi_grid(grid, world_size, evader_positions.device, evader_positions.dtype)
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
    # Fallback: flee from the nearest agent.
    away = relative_vectors(evader_positions[:, :, None, :], agent_positions[:, None, :, :], world_size, torus)
    dist = vector_norm(away)  # [B, M, N]
    nearest = dist.argmin(dim=-1)  # [B, M]
    flee = torch.gather(away, 2, nearest[..., None, None].expand(B, M, 1, 2)).squeeze(2)
    flee = flee / flee.norm(dim=-1, keepdim=True).clamp(min=1e-12) * world_size
    return torch.where((count > 0)[..., None], centroid, flee)
