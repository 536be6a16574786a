"""World geometry: wrapping, minimum-image vectors, pairwise distances, start layouts.

The world is the square ``[0, W]^2``. On a torus positions live in ``[0, W)`` and every relative
vector uses the minimum-image convention (each axis in ``[-W/2, W/2]``); in a bordered world
positions are clipped to ``[0, W]`` and vectors are plain differences.

All functions are batched over leading dimensions and run without Python loops over worlds or
agents. Relative vectors are computed so that ``vec(a, b) == -vec(b, a)`` bit for bit, which makes
distances, and hence radius culling, exactly symmetric.
"""

from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

__all__ = [
    "circle_positions",
    "minimum_image",
    "off_diagonal",
    "off_diagonal_view",
    "pairwise_distances",
    "pairwise_planes",
    "pairwise_vectors",
    "relative_vectors",
    "stack_columns",
    "uniform_positions",
    "vector_norm",
    "wrap",
]


def wrap(positions: Tensor, world_size: float, torus: bool) -> Tensor:
    """Bring positions ``[..., 2]`` back into the world.

    Torus: modulo ``W`` into ``[0, W)`` (a value that rounds to ``W`` is mapped to ``0``);
    bordered: clipped to ``[0, W]``. Returns a tensor of the same shape.
    """
    if torus:
        p = torch.remainder(positions, world_size)
        # remainder(-tiny, W) rounds to W in floating point: fold it back to 0.
        return torch.where(p >= world_size, p - world_size, p)
    return positions.clamp(0.0, world_size)


def minimum_image(vectors: Tensor, world_size: float, torus: bool) -> Tensor:
    """Minimum-image version of difference vectors (any shape, e.g. ``[..., 2]``; identity when not a torus).

    On a torus every component ends in ``[-W/2, W/2]``; the map is odd (``f(-x) == -f(x)``
    exactly), so relative vectors between two points are exact negatives of each other.
    Elementwise, so the result of a component does not depend on the tensor layout.
    """
    if not torus:
        return vectors
    d = vectors / world_size
    d.round_()
    d.mul_(-world_size).add_(vectors)
    # Rounding can leave a component one ulp beyond W/2: clamp (odd, like the lines above).
    half = 0.5 * world_size
    return d.clamp_(-half, half)


def vector_norm(vectors: Tensor) -> Tensor:
    """``[...]`` Euclidean length of ``[..., 2]`` vectors, ``sqrt(x^2 + y^2)``.

    The one formula used everywhere (culling paths, rewards, features), so all agree bit for bit.
    """
    x, y = vectors[..., 0], vectors[..., 1]
    return torch.sqrt(x * x + y * y)


def relative_vectors(to: Tensor, frm: Tensor, world_size: float, torus: bool) -> Tensor:
    """``to - frm`` with the minimum image: the vector from ``frm`` to ``to`` (broadcast ``[..., 2]``)."""
    return minimum_image(to - frm, world_size, torus)


def pairwise_vectors(positions: Tensor, world_size: float, torus: bool) -> Tensor:
    """``[B, N, N, 2]`` vectors ``v[b, i, j] = p[b, j] - p[b, i]`` (minimum image) for positions ``[B, N, 2]``.

    Row ``i`` holds where every agent ``j`` is as seen from agent ``i``.
    """
    return relative_vectors(positions[:, None, :, :], positions[:, :, None, :], world_size, torus)


def pairwise_distances(positions: Tensor, world_size: float, torus: bool) -> Tensor:
    """``[B, N, N]`` distances ``d[b, i, j] = |p[b, j] - p[b, i]|`` (minimum image); diagonal is 0.

    Exactly symmetric: ``d[b, i, j] == d[b, j, i]``. Computed axis by axis (contiguous ``[B, N, N]``
    planes), with the same elementwise operations as :func:`relative_vectors` + :func:`vector_norm`.
    """
    x, y = positions[..., 0], positions[..., 1]
    dx = minimum_image(x[:, None, :] - x[:, :, None], world_size, torus)
    dy = minimum_image(y[:, None, :] - y[:, :, None], world_size, torus)
    dx.mul_(dx).add_(dy * dy)
    return dx.sqrt_()


_PLANE_CHUNK_ELEMENTS = 1 << 18


def pairwise_planes(
    positions: Tensor, world_size: float, torus: bool, out: Optional[tuple[Tensor, Tensor, Tensor]] = None
) -> tuple[Tensor, Tensor, Tensor]:
    """``(dx, dy, d)``, three contiguous ``[B, N, N]`` planes for positions ``[B, N, 2]`` (world units).

    ``(dx, dy)[b, i, j] = p[b, j] - p[b, i]`` (minimum image) and ``d = sqrt(dx^2 + dy^2)``: the same
    elementwise operations as :func:`pairwise_vectors` + :func:`vector_norm` and
    :func:`pairwise_distances`, so all agree bit for bit (``d`` is exactly symmetric, diagonal 0).
    The envs compute these once per step and reuse them for rewards, metrics, culling and edge features.

    Worlds are processed in chunks of about 2^18 pair entries, so the temporaries stay in cache;
    ``out``: three preallocated ``[B, N, N]`` tensors to write into (the envs reuse theirs every step).
    """
    B, N, _ = positions.shape
    if out is None:
        out = (positions.new_empty(B, N, N), positions.new_empty(B, N, N), positions.new_empty(B, N, N))
    dx, dy, d = out
    chunk = max(1, _PLANE_CHUNK_ELEMENTS // max(1, N * N))
    for lo in range(0, B, chunk):
        hi = min(B, lo + chunk)
        x, y = positions[lo:hi, :, 0], positions[lo:hi, :, 1]
        cx = minimum_image(x[:, None, :] - x[:, :, None], world_size, torus)
        cy = minimum_image(y[:, None, :] - y[:, :, None], world_size, torus)
        dx[lo:hi] = cx
        dy[lo:hi] = cy
        torch.sqrt(cx * cx + cy * cy, out=d[lo:hi])
    return dx, dy, d


def off_diagonal(t: Tensor) -> Tensor:
    """``[B, N, N-1, ...]`` copy of ``t [B, N, N, ...]`` without the diagonal ``t[:, i, i]``.

    Row ``i`` keeps ``t[:, i, j]`` for ``j != i`` in increasing ``j``: the order of
    :func:`swarm.full_edges` (receiver ``i``, then sender ``j``). Strided views, one copy, no index tensor.
    """
    B, N = t.shape[0], t.shape[1]
    rest = tuple(t.shape[3:])
    if N <= 1:
        return t.new_empty((B, N, 0) + rest)
    return off_diagonal_view(t).reshape((B, N, N - 1) + rest)


def off_diagonal_view(t: Tensor) -> Tensor:
    """A ``[B, N-1, N, ...]`` strided *view* of the off-diagonal entries of ``t [B, N, N, ...]`` (``N >= 2``).

    Read row-major, it lists the same entries in the same order as :func:`off_diagonal` (whose shape
    is ``[B, N, N-1, ...]``), so it can be copied straight into a preallocated output.
    """
    B, N = t.shape[0], t.shape[1]
    rest = tuple(t.shape[3:])
    flat = t.reshape((B, N * N) + rest)[:, 1:]
    return flat.reshape((B, N - 1, N + 1) + rest)[:, :, :N]


def stack_columns(columns: list[Tensor]) -> Tensor:
    """``[n, len(columns)]``: the flattened tensors side by side (like ``torch.stack(..., dim=1)``, faster on CPU).

    Each column is copied straight into a preallocated output; inputs may be strided views of ``n`` elements.
    """
    first = columns[0]
    out = first.new_empty(first.numel(), len(columns))
    for k, c in enumerate(columns):
        out[:, k].view(c.shape).copy_(c)
    return out


def uniform_positions(
    shape: tuple[int, ...],
    world_size: float,
    margin: float,
    generator: Optional[torch.Generator],
    device: torch.device,
    dtype: torch.dtype,
) -> Tensor:
    """Uniform random positions ``[*shape, 2]`` in ``[margin W, (1 - margin) W]^2``."""
    u = torch.rand(*shape, 2, generator=generator, device=device, dtype=dtype)
    lo = margin * world_size
    return lo + u * (world_size - 2.0 * lo)


def circle_positions(
    num: int,
    world_size: float,
    diameter: float,
    device: torch.device,
    dtype: torch.dtype,
    angle_offset: float = 0.0,
) -> Tensor:
    """``[num, 2]`` points evenly spaced on a circle of the given diameter centred at ``(W/2, W/2)``.

    Point ``i`` sits at angle ``angle_offset + 2 pi i / num`` (counter-clockwise from +x).
    """
    angles = angle_offset + 2.0 * math.pi * torch.arange(num, device=device, dtype=torch.float64) / num
    pts = torch.stack([torch.cos(angles), torch.sin(angles)], dim=-1) * (0.5 * diameter) + 0.5 * world_size
    return pts.to(dtype)
