"""Neighbour selection ("culling") for observation graphs, batched over worlds.

Every builder takes positions of ``B`` worlds and returns ``(senders, receivers, n_edge)``:
``senders [E]`` and ``receivers [E]`` are int64 *global* rows (world ``b``'s node ``i`` is row
``b * N + i``), ``n_edge [B]`` int64 counts. Edges point sender -> receiver (the receiver observes
the sender) and are grouped world after world, as :class:`graphblocks.GraphsTuple` requires.
No neighbour list is ever truncated.

Culling methods
===============
- ``None`` (:func:`full_edges`): every agent receives from every other agent, ``N (N - 1)`` edges per world.
- radius ``r`` (:func:`radius_edges`): ``j -> i`` iff ``0 < d_ij < r`` (the rule of ma_envs; ``d_ij``
  uses the minimum image on a torus). Symmetric by construction: distances are bitwise symmetric.
  Two paths give identical edge lists (sorted by receiver, then sender):

  * ``"dense"``: all ``N^2`` pairs per world; fine for small ``N``.
  * ``"cells"``: a cell list. Each world is cut into ``n x n`` cells of side ``W / n >= r``
    (``n <= sqrt(N)`` so cells hold about one agent or more); an agent only tests the agents of
    its own and the 8 surrounding cells (wrapping on a torus), so the work is
    ``O(N + candidates)`` with ``candidates ~ (9 / pi) E`` for ``W/n ~ r``. Vectorized with a
    sort by cell id and ``repeat_interleave``; no Python loop over worlds, cells or agents.
    A torus needs ``n >= 3`` (otherwise the 9 neighbour cells are not distinct); below that the
    dense path is used.
  * ``"auto"`` (default): cells when ``N >= cell_min_agents`` (default 256), else dense.
- kNN ``k`` (:func:`knn_edges`): directed; each agent receives from its ``min(k, N - 1)`` nearest
  other agents (ties broken by ``torch.topk``). Dense ``O(N^2)`` per world.

Bipartite edges (:func:`bipartite_edges`, e.g. evader -> agent) follow the same method: ``None``:
every (active) source to every receiver; radius: ``d < r`` (no self pair to exclude, so ``d = 0``
counts); kNN: each receiver gets its ``min(k, M_active)`` nearest active sources, chosen among the
sources only (so evaders never push agents out of an agent's kNN list, and vice versa).
"""

from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

from .geometry import minimum_image, pairwise_distances, relative_vectors, vector_norm

__all__ = [
    "CULLING_METHODS",
    "RADIUS_METHODS",
    "bipartite_edges",
    "bipartite_edges_from_distances",
    "edge_features",
    "full_edges",
    "knn_edges",
    "knn_edges_from_distances",
    "radius_edges",
    "radius_edges_from_distances",
    "uses_cell_list",
]

CULLING_METHODS = (None, "radius", "knn")
RADIUS_METHODS = ("auto", "dense", "cells")

EdgeList = tuple[Tensor, Tensor, Tensor]


def _from_mask(mask: Tensor, num_src: int, num_dst: int) -> EdgeList:
    """Edges from a ``[B, N_dst, N_src]`` bool mask (``mask[b, i, j]``: ``j -> i``), sorted by (b, i, j)."""
    b, i, j = mask.nonzero(as_tuple=True)
    return b * num_src + j, b * num_dst + i, mask.sum(dim=(1, 2)).to(torch.int64)


def full_edges(num_graphs: int, num_nodes: int, device: torch.device | str = "cpu") -> EdgeList:
    """All ``j -> i`` edges with ``i != j``: ``senders, receivers [B N (N-1)]``, ``n_edge [B]``.

    Sorted by receiver then sender; depends only on the sizes, so callers may cache it.
    """
    mask = ~torch.eye(num_nodes, dtype=torch.bool, device=device)
    return _from_mask(mask.expand(num_graphs, num_nodes, num_nodes), num_nodes, num_nodes)


def radius_edges(
    positions: Tensor,
    radius: float,
    world_size: float,
    torus: bool,
    method: str = "auto",
    cell_min_agents: int = 256,
) -> EdgeList:
    """Symmetric radius graph: ``j -> i`` iff ``0 < d_ij < radius``, for positions ``[B, N, 2]``.

    ``method``: ``"dense"``, ``"cells"`` (cell list, near-linear in the number of edges) or
    ``"auto"`` (cells for ``N >= cell_min_agents``). Both paths return the same edges, sorted by
    receiver then sender. Returns ``senders [E]``, ``receivers [E]`` (global rows) and ``n_edge [B]``.
    """
    if method not in RADIUS_METHODS:
        raise ValueError(f"radius method: expected one of {RADIUS_METHODS}, got {method!r}")
    B, N, _ = positions.shape
    use_cells = method == "cells" or (method == "auto" and N >= cell_min_agents)
    if use_cells:
        n = _num_cells(radius, world_size, N)
        if torus and n < 3:
            use_cells = False
    if not use_cells:
        return radius_edges_from_distances(pairwise_distances(positions, world_size, torus), radius)
    return _radius_edges_cells(positions, radius, world_size, torus, n)


def uses_cell_list(num_agents: int, radius: float, world_size: float, torus: bool, method: str = "auto",
                   cell_min_agents: int = 256) -> bool:
    """Whether :func:`radius_edges` takes the cell-list path for these settings (else the dense one)."""
    use_cells = method == "cells" or (method == "auto" and num_agents >= cell_min_agents)
    return use_cells and not (torus and _num_cells(radius, world_size, num_agents) < 3)


def radius_edges_from_distances(distances: Tensor, radius: float) -> EdgeList:
    """The dense radius path on precomputed pairwise distances ``[B, N, N]``: ``j -> i`` iff ``0 < d_ij < radius``.

    Same edges, order and counts as ``radius_edges(..., method="dense")`` on the positions the distances came from.
    """
    N = distances.shape[1]
    return _from_mask((distances > 0) & (distances < radius), N, N)


def _num_cells(radius: float, world_size: float, num_agents: int) -> int:
    """Cells per axis: side ``W / n >= radius`` (with a relative safety margin), ``n <= sqrt(N)``."""
    n = int(math.floor(world_size / radius * (1.0 - 1e-5))) if radius > 0 else 1
    return max(1, min(n, int(math.isqrt(max(num_agents, 1)))))


_OFFSETS = [(dx, dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]


def _radius_edges_cells(positions: Tensor, radius: float, world_size: float, torus: bool, n: int) -> EdgeList:
    B, N, _ = positions.shape
    device = positions.device
    flat = positions.reshape(B * N, 2)
    rows = torch.arange(B * N, device=device)
    world = rows // N
    cell_side = world_size / n
    c = torch.floor(flat / cell_side).to(torch.int64).clamp_(0, n - 1)  # [BN, 2]
    cells_per_world = n * n
    cell_id = world * cells_per_world + c[:, 1] * n + c[:, 0]
    order = torch.argsort(cell_id, stable=True)
    counts = torch.bincount(cell_id, minlength=B * cells_per_world)
    starts = torch.cumsum(counts, 0) - counts

    off = torch.tensor(_OFFSETS, device=device, dtype=torch.int64)  # [9, 2]
    nc = c[:, None, :] + off[None, :, :]  # [BN, 9, 2]
    if torus:
        nc = torch.remainder(nc, n)
        valid = torch.ones(nc.shape[:2], dtype=torch.bool, device=device)
    else:
        valid = ((nc >= 0) & (nc < n)).all(-1)
        nc = nc.clamp(0, n - 1)
    ncid = world[:, None] * cells_per_world + nc[..., 1] * n + nc[..., 0]  # [BN, 9]
    cnt = (counts[ncid] * valid).reshape(-1)  # [BN * 9]
    total = int(cnt.sum())
    slot = torch.repeat_interleave(torch.arange(cnt.shape[0], device=device), cnt, output_size=total)
    slot_start = torch.cumsum(cnt, 0) - cnt
    within = torch.arange(total, device=device) - slot_start[slot]
    cand = order[starts[ncid.reshape(-1)][slot] + within]  # sender rows
    recv = slot // len(_OFFSETS)  # receiver rows

    v = minimum_image(flat[cand] - flat[recv], world_size, torus)
    d = vector_norm(v)
    keep = (d > 0) & (d < radius)
    cand, recv = cand[keep], recv[keep]
    key = recv * (B * N) + cand
    key, _ = torch.sort(key)
    receivers, senders = key // (B * N), key % (B * N)
    n_edge = torch.bincount(receivers // N, minlength=B).to(torch.int64)
    return senders, receivers, n_edge


def knn_edges(positions: Tensor, k: int, world_size: float, torus: bool) -> EdgeList:
    """kNN graph for positions ``[B, N, 2]``: each agent receives from its ``min(k, N - 1)`` nearest others.

    Directed (``j`` may see ``i`` without ``i`` seeing ``j``). Edges are grouped by receiver,
    senders ordered nearest first. Returns ``senders [E]``, ``receivers [E]``, ``n_edge [B]``
    with ``E = B N min(k, N - 1)``.
    """
    return knn_edges_from_distances(pairwise_distances(positions, world_size, torus), k, inplace=True)


def knn_edges_from_distances(distances: Tensor, k: int, inplace: bool = False) -> EdgeList:
    """:func:`knn_edges` on precomputed pairwise distances ``[B, N, N]`` (zero diagonal).

    ``inplace``: the diagonal of ``distances`` may be overwritten with ``inf`` (else a copy is made).
    """
    B, N, _ = distances.shape
    kk = min(int(k), N - 1)
    device = distances.device
    if kk <= 0:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return empty, empty.clone(), torch.zeros(B, dtype=torch.int64, device=device)
    d = distances if inplace else distances.clone()
    d.diagonal(dim1=1, dim2=2).fill_(float("inf"))
    idx = torch.topk(d, kk, dim=-1, largest=False, sorted=True).indices  # [B, N, kk]
    base = (torch.arange(B, device=device) * N)[:, None, None]
    senders = (idx + base).reshape(-1)
    receivers = (torch.arange(N, device=device)[None, :, None] + base).expand(B, N, kk).reshape(-1)
    n_edge = torch.full((B,), N * kk, dtype=torch.int64, device=device)
    return senders, receivers, n_edge


def bipartite_edges(
    src_positions: Tensor,
    dst_positions: Tensor,
    culling: Optional[str],
    world_size: float,
    torus: bool,
    radius: Optional[float] = None,
    k: Optional[int] = None,
    src_active: Optional[Tensor] = None,
) -> EdgeList:
    """Edges from sources ``[B, M, 2]`` to receivers ``[B, N, 2]`` (e.g. evader -> agent).

    ``culling``: ``None`` (all pairs), ``"radius"`` (``d < radius``) or ``"knn"`` (each receiver
    gets its ``min(k, M_active)`` nearest sources). ``src_active [B, M]`` bool drops inactive
    sources. Senders are global source rows (``b M + m``), receivers global receiver rows
    (``b N + i``); sorted by world, receiver, source. Returns ``senders, receivers [E]``, ``n_edge [B]``.
    """
    v = relative_vectors(src_positions[:, None, :, :], dst_positions[:, :, None, :], world_size, torus)
    return bipartite_edges_from_distances(vector_norm(v), culling, radius=radius, k=k, src_active=src_active)


def bipartite_edges_from_distances(
    d: Tensor,
    culling: Optional[str],
    radius: Optional[float] = None,
    k: Optional[int] = None,
    src_active: Optional[Tensor] = None,
) -> EdgeList:
    """:func:`bipartite_edges` on precomputed distances ``d [B, N_dst, M_src]`` (``d[b, i, m]``: source ``m`` to receiver ``i``)."""
    B, N, M = d.shape
    active = (
        torch.ones(B, 1, M, dtype=torch.bool, device=d.device) if src_active is None else src_active[:, None, :]
    )
    if culling is None:
        mask = active.expand(B, N, M)
    elif culling == "radius":
        mask = (d < radius) & active
    elif culling == "knn":
        kk = min(int(k), M)
        mask = torch.zeros(B, N, M, dtype=torch.bool, device=d.device)
        if kk > 0:
            dm = d.masked_fill(~active, float("inf"))
            idx = torch.topk(dm, kk, dim=-1, largest=False).indices
            mask.scatter_(-1, idx, True)
            mask &= active
    else:
        raise ValueError(f"culling: expected one of {CULLING_METHODS}, got {culling!r}")
    return _from_mask(mask, M, N)


def edge_features(
    src_flat: Tensor,
    dst_flat: Tensor,
    senders: Tensor,
    receivers: Tensor,
    world_size: float,
    torus: bool,
) -> Tensor:
    """``[E, 3]`` edge features ``(dx, dy, d) / W`` with ``(dx, dy) = p_sender - p_receiver`` (minimum image).

    ``src_flat [N_src, 2]`` and ``dst_flat [N_dst, 2]`` are the flattened positions the global
    sender/receiver rows index. The vector points from the receiver to the sender: where the
    observed neighbour is, seen from the observing agent.
    """
    v = minimum_image(src_flat[senders] - dst_flat[receivers], world_size, torus)
    d = vector_norm(v)[:, None]
    return torch.cat([v, d], dim=-1) / world_size
