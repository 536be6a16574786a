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

- pursuit (:func:`evader_distances`): single evader ``d_p = min_i d_i / W`` (default) or
  ``mean_i d_i / W`` with ``d_i`` agent ``i``'s distance to the evader; multi-evader pursuit has no
  distance term: ``reward = catches - c_v v_p``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .geometry import pairwise_distances, relative_vectors, vector_norm

__all__ = [
    "dispersion_score",
    "dispersion_score_from_distances",
    "evader_distances",
    "mean_pairwise_distance",
    "nearest_neighbor_distance",
    "velocity_penalty",
]


def velocity_penalty(actions: Tensor) -> Tensor:
    """``[B]`` mean over agents of ``|a|^2`` for clipped actions ``[B, N, 2]`` (velocity / max speed)."""
    return (actions * actions).sum(-1).mean(-1)


def _off_diagonal(n: int, device: torch.device) -> Tensor:
    return ~torch.eye(n, dtype=torch.bool, device=device)


def mean_pairwise_distance(positions: Tensor, world_size: float, torus: bool) -> Tensor:
    """``[B]`` mean over unordered pairs ``i < j`` of ``d_ij / W`` for positions ``[B, N, 2]`` (``N >= 2``)."""
    N = positions.shape[1]
    d = pairwise_distances(positions, world_size, torus)
    return d.sum(dim=(1, 2)) / (N * (N - 1) * world_size)


def nearest_neighbor_distance(positions: Tensor, world_size: float, torus: bool) -> Tensor:
    """``[B]`` mean over agents of the distance to the nearest other agent, / W (``N >= 2``)."""
    N = positions.shape[1]
    d = pairwise_distances(positions, world_size, torus)
    d = d.masked_fill(~_off_diagonal(N, d.device), float("inf"))
    return d.min(-1).values.mean(-1) / world_size


def dispersion_score(positions: Tensor, world_size: float, torus: bool, fn: str) -> Tensor:
    """``[B]`` spread score ``S`` (higher = more spread) for positions ``[B, N, 2]``; see the module docstring.

    ``fn``: ``"x"``, ``"x^2"``, ``"sqrt"`` (means over pairs ``i < j``), ``"min"``, ``"max"``
    (means over agents of the nearest / farthest other agent's distance). All in units of W.
    """
    return dispersion_score_from_distances(pairwise_distances(positions, world_size, torus) / world_size, fn)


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
