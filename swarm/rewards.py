"""Reward terms, as pure batched functions (no state), so they can be checked on hand-built states.

The thesis writes the reward as a sum of penalties ``r = v_p + d_p``; the environments return
``reward = -(c_v v_p + c_d d_p)`` (higher is better), ``c_v = velocity_coef``, ``c_d = distance_coef``.
All distances use the minimum image on a torus and are measured in units of the world size W.

- ``v_p`` (:func:`velocity_penalty`): mean over agents of ``|a_i|^2``, ``a_i`` the *clipped action*,
  i.e. the velocity divided by the max speed (so ``v_p`` is in ``[0, 2]`` and does not depend on W or
  the speed setting).
- rendezvous ``d_p`` (:func:`mean_pairwise_distance`): mean over the ``N (N-1) / 2`` unordered pairs
  of ``d_ij / W``.
- dispersion: ``d_p = -S`` with the spread score ``S`` (:func:`dispersion_score`), so
  ``reward = c_d S - c_v v_p`` grows with spread. With ``x_ij = d_ij / W`` and ``i != j`` always
  (self-distances are excluded: including the zero diagonal makes ``min`` identically 0, a likely
  reason the thesis' ``min`` variant could not learn):

  * ``"x"``: ``S = mean_{i<j} x_ij``; ``"x^2"``: ``mean_{i<j} x_ij^2``; ``"sqrt"``: ``mean_{i<j} sqrt(x_ij)``;
  * ``"min"``: ``S = mean_i min_{j != i} x_ij`` (mean nearest-neighbour distance: every agent wants
    room around itself; maximal for an even spread);
  * ``"max"``: ``S = mean_i max_{j != i} x_ij`` (mean distance to the farthest agent).

Large swarms (:data:`PAIRWISE_METHODS`): the all-pairs terms (mean pairwise distance, the ``"x"``,
``"x^2"``, ``"sqrt"`` and ``"max"`` scores) cost ``O(N^2)`` per world. ``"dense"`` builds the
``[B, N, N]`` distances (small N; the envs share them with the observation); ``"chunked"``
(:func:`pair_means_chunked`) is exact and streams rows, ``O(N^2)`` time but ``O(N)`` memory, equal to
dense up to the rounding of the sums (minima and maxima bit for bit); ``"sampled"``
(:func:`pair_means_sampled`) averages over a fixed balanced set of ``partners * N`` pairs
(:func:`sample_pairs`), ``O(N partners)``. The nearest-neighbour terms have an exact ``O(N k)`` form on
a cell list (:func:`nearest_neighbor_distance` with ``method="cells"``), bit for bit the dense one.

- pursuit (:func:`evader_distances`): single evader ``d_p = min_i d_i / W`` (default) or
  ``mean_i d_i / W`` with ``d_i`` agent ``i``'s distance to the evader; multi-evader pursuit has no
  distance term: ``reward = catches - c_v v_p``.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from .culling import knn_neighbors
from .geometry import minimum_image, pairwise_distances, relative_vectors, vector_norm

__all__ = [
    "PAIRWISE_METHODS",
    "all_pairs_closer",
    "dispersion_score",
    "dispersion_score_from_distances",
    "evader_distances",
    "mean_pairwise_distance",
    "nearest_neighbor_distance",
    "pair_means_chunked",
    "pair_means_sampled",
    "sample_pairs",
    "velocity_penalty",
]

#: How the all-pairs terms are computed (see the module docstring); "auto" is resolved by the envs.
PAIRWISE_METHODS = ("auto", "dense", "chunked", "sampled")
_PAIR_FNS = ("x", "x^2", "sqrt", "max")


def velocity_penalty(actions: Tensor) -> Tensor:
    """``[B]`` mean over agents of ``|a|^2`` for clipped actions ``[B, N, 2]`` (velocity / max speed)."""
    return (actions * actions).sum(-1).mean(-1)


def _off_diagonal(n: int, device: torch.device) -> Tensor:
    return ~torch.eye(n, dtype=torch.bool, device=device)


def mean_pairwise_distance(
    positions: Tensor,
    world_size: float,
    torus: bool,
    method: str = "dense",
    pairs: Optional[tuple[Tensor, Tensor]] = None,
) -> Tensor:
    """``[B]`` mean over unordered pairs ``i < j`` of ``d_ij / W`` for positions ``[B, N, 2]`` (``N >= 2``).

    ``method``: ``"dense"``, ``"chunked"`` (exact, ``O(N)`` memory) or ``"sampled"`` (over ``pairs``,
    see :func:`sample_pairs`).
    """
    if method != "dense":
        return _pair_means(positions, world_size, torus, ("x",), method, pairs)["x"]
    N = positions.shape[1]
    d = pairwise_distances(positions, world_size, torus)
    return d.sum(dim=(1, 2)) / (N * (N - 1) * world_size)


def nearest_neighbor_distance(positions: Tensor, world_size: float, torus: bool, method: str = "dense") -> Tensor:
    """``[B]`` mean over agents of the distance to the nearest other agent, / W (``N >= 2``).

    ``method``: ``"dense"`` (the ``[B, N, N]`` distances) or ``"cells"`` (:func:`swarm.knn_neighbors`
    with ``k = 1``, ``O(N)`` for spread-out agents); both give the same numbers bit for bit.
    """
    if method == "cells":
        return knn_neighbors(positions, 1, world_size, torus)[1][..., 0].mean(-1) / world_size
    if method != "dense":
        raise ValueError(f"nearest_neighbor_distance method: expected 'dense' or 'cells', got {method!r}")
    N = positions.shape[1]
    d = pairwise_distances(positions, world_size, torus)
    d = d.masked_fill(~_off_diagonal(N, d.device), float("inf"))
    return d.min(-1).values.mean(-1) / world_size


def dispersion_score(
    positions: Tensor,
    world_size: float,
    torus: bool,
    fn: str,
    method: str = "dense",
    pairs: Optional[tuple[Tensor, Tensor]] = None,
) -> Tensor:
    """``[B]`` spread score ``S`` (higher = more spread) for positions ``[B, N, 2]``; see the module docstring.

    ``fn``: ``"x"``, ``"x^2"``, ``"sqrt"`` (means over pairs ``i < j``), ``"min"``, ``"max"``
    (means over agents of the nearest / farthest other agent's distance). All in units of W.
    ``method``: ``"dense"``, ``"chunked"`` or ``"sampled"`` (not for ``"max"``); ``"min"`` is exact
    on a cell list for the last two.
    """
    if method == "dense":
        return dispersion_score_from_distances(pairwise_distances(positions, world_size, torus) / world_size, fn)
    if fn == "min":  # the dense formula: mean of min(d / W) (= min(d) / W exactly)
        return (knn_neighbors(positions, 1, world_size, torus)[1][..., 0] / world_size).mean(-1)
    return _pair_means(positions, world_size, torus, (fn,), method, pairs)[fn]


def dispersion_score_from_distances(x: Tensor, fn: str) -> Tensor:
    """``[B]`` spread score from normalized pairwise distances ``x [B, N, N]`` (``d_ij / W``, zero diagonal)."""
    N = x.shape[1]
    off = _off_diagonal(N, x.device)
    if fn in ("x", "x^2", "sqrt"):
        fx = {"x": x, "x^2": x * x, "sqrt": torch.sqrt(x)}[fn]
        return (fx * off).sum(dim=(1, 2)) / (N * (N - 1))
    if fn == "min":
        return x.masked_fill(~off, float("inf")).min(-1).values.mean(-1)
    if fn == "max":
        return x.masked_fill(~off, float("-inf")).max(-1).values.mean(-1)
    raise ValueError(f"dispersion fn: expected one of x, x^2, sqrt, min, max; got {fn!r}")


def evader_distances(agent_positions: Tensor, evader_positions: Tensor, world_size: float, torus: bool) -> Tensor:
    """``[B, N, M]`` distances (world units) between agents ``[B, N, 2]`` and evaders ``[B, M, 2]``."""
    v = relative_vectors(evader_positions[:, None, :, :], agent_positions[:, :, None, :], world_size, torus)
    return vector_norm(v)


# ------------------------------------------------------------------ all-pairs terms for large swarms
_CHUNK_ELEMENTS = 1 << 18  # pair entries per chunk: the temporaries stay in cache


def _pair_fn(x: Tensor, fn: str) -> Tensor:
    """``f(x)`` of a pair term: ``"x"``, ``"x^2"`` or ``"sqrt"``."""
    if fn == "x^2":
        return x * x
    return torch.sqrt(x) if fn == "sqrt" else x


def _check_fns(fns: tuple[str, ...]) -> None:
    bad = [f for f in fns if f not in _PAIR_FNS]
    if bad:
        raise ValueError(f"pair terms: expected names from {_PAIR_FNS}, got {bad}")


def _pair_means(
    positions: Tensor,
    world_size: float,
    torus: bool,
    fns: tuple[str, ...],
    method: str,
    pairs: Optional[tuple[Tensor, Tensor]],
) -> dict[str, Tensor]:
    if method == "chunked":
        return pair_means_chunked(positions, world_size, torus, fns)
    if method == "sampled":
        if pairs is None:
            raise ValueError("method 'sampled' needs pairs (see swarm.sample_pairs)")
        return pair_means_sampled(positions, world_size, torus, fns, pairs)
    raise ValueError(f"method: expected one of {PAIRWISE_METHODS[1:]}, got {method!r}")


def _distance_rows(positions: Tensor, world_size: float, torus: bool):
    """Yields ``d [B, r, N]``: rows ``lo .. lo + r`` of the ``[B, N, N]`` pairwise distances, a few at a time.

    The numbers of :func:`swarm.pairwise_distances` bit for bit (same elementwise operations).
    """
    B, N, _ = positions.shape
    x, y = positions[..., 0], positions[..., 1]
    rows = max(1, _CHUNK_ELEMENTS // max(1, B * N))
    for lo in range(0, N, rows):
        hi = min(N, lo + rows)
        dx = minimum_image(x[:, None, :] - x[:, lo:hi, None], world_size, torus)
        dy = minimum_image(y[:, None, :] - y[:, lo:hi, None], world_size, torus)
        dx.mul_(dx).add_(dy * dy)
        yield dx.sqrt_()


def pair_means_chunked(positions: Tensor, world_size: float, torus: bool, fns: tuple[str, ...]) -> dict[str, Tensor]:
    """Exact all-pairs terms for positions ``[B, N, 2]``, streaming the distance matrix a few rows at a time.

    For each name in ``fns``: ``"x"``, ``"x^2"``, ``"sqrt"``: ``[B]`` mean over pairs ``i != j`` of
    ``f(d_ij / W)``; ``"max"``: ``[B]`` mean over agents of ``max_j d_ij / W``. ``O(B N^2)`` time,
    ``O(B N)`` memory besides the ``2^18``-entry chunks. Sums accumulate in float64, so they differ from
    the dense ones only by rounding; ``"max"`` equals the dense value bit for bit.
    """
    _check_fns(fns)
    B, N, _ = positions.shape
    sums = {f: torch.zeros(B, dtype=torch.float64, device=positions.device) for f in fns if f != "max"}
    row_max = []
    for d in _distance_rows(positions, world_size, torus):
        if "x" in sums:
            sums["x"] += d.sum(dim=(1, 2), dtype=torch.float64)  # the diagonal is 0: no mask needed
        x = d.div_(world_size)
        for f in ("x^2", "sqrt"):
            if f in sums:
                sums[f] += _pair_fn(x, f).sum(dim=(1, 2), dtype=torch.float64)
        if "max" in fns:
            row_max.append(x.amax(-1))  # the zero diagonal never exceeds the largest other distance
    out = {}
    for f, s in sums.items():
        scale = N * (N - 1) * (world_size if f == "x" else 1.0)
        out[f] = (s / scale).to(positions.dtype)
    if "max" in fns:
        out["max"] = torch.cat(row_max, dim=1).mean(-1)
    return out


def sample_pairs(
    num_agents: int, partners: int, seed: int = 0, device: torch.device | str = "cpu"
) -> tuple[Tensor, Tensor]:
    """A fixed balanced sample of ``partners * N`` distinct unordered agent pairs: ``(i [P], j [P])``.

    Pairs ``(s(a), s(a + h))`` for every ``a`` and ``partners`` distinct shifts ``h`` in
    ``[1, (N - 1) / 2]`` (indices mod N), with ``s`` a random permutation: every agent is in exactly
    ``2 partners`` pairs, and every pair is equally likely to be drawn, so the mean over the sample is an
    unbiased estimate of the mean over all pairs. Drawn from a generator seeded with ``seed`` (the envs
    use 0): the same pairs for every env of the same N.
    """
    half = (num_agents - 1) // 2
    if not 1 <= partners <= half:
        raise ValueError(f"partners: expected 1 <= partners <= (N - 1) // 2 = {half}, got {partners}")
    # Drawn on the CPU whatever the env's device: the same pairs on every device.
    g = torch.Generator(device="cpu").manual_seed(seed)
    perm = torch.randperm(num_agents, generator=g, device="cpu")
    shifts = torch.randperm(half, generator=g, device="cpu")[:partners] + 1
    a = torch.arange(num_agents, device="cpu")
    i = perm[a].repeat(partners)
    j = perm[(a[None, :] + shifts[:, None]) % num_agents].reshape(-1)
    return i.to(device), j.to(device)


def pair_means_sampled(
    positions: Tensor, world_size: float, torus: bool, fns: tuple[str, ...], pairs: tuple[Tensor, Tensor]
) -> dict[str, Tensor]:
    """``[B]`` means of ``f(d_ij / W)`` over the sampled ``pairs`` (:func:`sample_pairs`), for ``fns`` of
    ``"x"``, ``"x^2"``, ``"sqrt"`` (``"max"`` is not estimable from a sample). ``O(B P)``.

    Accuracy (docs/swarm.md): relative error of the mean distance about ``0.3 / sqrt(P)`` for spread
    agents; it is a fixed function of the state, so its step-to-step changes follow the exact ones.
    """
    _check_fns(fns)
    if "max" in fns:
        raise ValueError(
            "pair_means_sampled: 'max' (a maximum over all partners) cannot be estimated from "
            "sampled pairs; use pair_means_chunked"
        )
    i, j = pairs
    B, P = positions.shape[0], i.shape[0]
    x, y = positions[..., 0].contiguous(), positions[..., 1].contiguous()
    sums = {f: torch.zeros(B, dtype=torch.float64, device=positions.device) for f in fns}
    step = max(1, _CHUNK_ELEMENTS // B)  # blocks of pairs that stay in cache
    for lo in range(0, P, step):
        ii, jj = i[lo : lo + step], j[lo : lo + step]
        # axis by axis on contiguous planes: the operations of swarm.pairwise_distances
        dx = minimum_image(x.index_select(1, jj) - x.index_select(1, ii), world_size, torus)
        dy = minimum_image(y.index_select(1, jj) - y.index_select(1, ii), world_size, torus)
        dx.mul_(dx).add_(dy * dy)
        d = dx.sqrt_().div_(world_size)
        for f in fns:
            sums[f] += _pair_fn(d, f).sum(-1, dtype=torch.float64)
    return {f: (s / P).to(positions.dtype) for f, s in sums.items()}


def all_pairs_closer(positions: Tensor, world_size: float, torus: bool, limit: float) -> Tensor:
    """``[B]`` bool: every pairwise distance ``d_ij / W < limit`` (rendezvous success), exactly, for ``[B, N, 2]``.

    Decided from agent 0's distances where they settle it (some ``d_0j / W >= limit``: no; all below
    ``limit / 2``, so every pair is closer by the triangle inequality: yes), in ``O(N)``; the other
    worlds stream their rows (``O(N^2)`` time, ``O(N)`` memory). Equals the dense
    ``pairwise_distances(...).amax((1, 2)) / W < limit``.
    """
    p0 = positions[:, :1]
    x0 = vector_norm(minimum_image(positions - p0, world_size, torus)).amax(-1) / world_size  # [B]
    no = x0 >= limit
    # d_ij <= d_0i + d_0j; the relative margin absorbs the rounding of the computed distances
    yes = x0 < 0.5 * limit * (1.0 - 1e-5)
    out = yes.clone()
    open_worlds = (~no & ~yes).nonzero().flatten()
    if open_worlds.numel():
        top = torch.stack(
            [d.amax(dim=(1, 2)) for d in _distance_rows(positions[open_worlds], world_size, torus)], -1
        ).amax(-1)
        out[open_worlds] = top / world_size < limit
    return out
