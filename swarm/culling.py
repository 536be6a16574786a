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
  other agents, nearest first. Two paths:

  * ``"dense"``: ``torch.topk`` on all ``N^2`` distances (equal distances in any order);
  * ``"cells"`` (:func:`knn_neighbors`): a ring search on a cell list. Cells hold about
    ``0.375 k`` agents; each agent takes the agents of the ``(2 R + 1)^2`` cells around it
    (``R = 1, 2, 3, 4, 6, 9, ...``) until its ``k`` nearest are certain: nearer than
    ``R * side + (its distance to its own cell's border)``, below which nothing outside the block
    can be. Where agents crowd, the grid is refined (and hashed: only occupied cells are stored).
    Work ``O(N k)`` for spread agents; the candidates are handled in chunks, so memory stays
    bounded even when agents pile up. Equal distances are ordered by index: the result is exactly
    the dense distance matrix's rows sorted by (distance, index);
  * ``"auto"`` (default): cells when ``N >= cell_min_agents``, else dense.

Bipartite edges (:func:`bipartite_edges`, e.g. evader -> agent) follow the same method: ``None``:
every (active) source to every receiver; radius: ``d < r`` (no self pair to exclude, so ``d = 0``
counts); kNN: each receiver gets its ``min(k, M_active)`` nearest active sources, chosen among the
sources only (so evaders never push agents out of an agent's kNN list, and vice versa).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

import torch
from torch import Tensor

from .geometry import minimum_image, pairwise_distances, relative_vectors, vector_norm

__all__ = [
    "CULLING_METHODS",
    "KNN_METHODS",
    "RADIUS_METHODS",
    "bipartite_edges",
    "bipartite_edges_from_distances",
    "edge_features",
    "full_edges",
    "knn_edges",
    "knn_edges_from_distances",
    "knn_edges_from_neighbors",
    "knn_neighbors",
    "knn_uses_cell_list",
    "radius_edges",
    "radius_edges_from_distances",
    "uses_cell_list",
]

CULLING_METHODS = (None, "radius", "knn")
RADIUS_METHODS = ("auto", "dense", "cells")
KNN_METHODS = ("auto", "dense", "cells")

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
    use_cells = method == "cells" or (method == "auto" and cell_min_agents <= N)
    if use_cells:
        n = _num_cells(radius, world_size, N)
        if torus and n < 3:
            use_cells = False
    if not use_cells:
        return radius_edges_from_distances(pairwise_distances(positions, world_size, torus), radius)
    return _radius_edges_cells(positions, radius, world_size, torus, n)


def uses_cell_list(
    num_agents: int, radius: float, world_size: float, torus: bool, method: str = "auto", cell_min_agents: int = 256
) -> bool:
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


# ------------------------------------------------------------------ cell lists
# Candidate pairs handled at once: bounds the memory where agents crowd into few cells (a cell list
# then tests many pairs; the work grows, the memory does not).
_MAX_CANDIDATES = 1 << 21


class _CellGrid(NamedTuple):
    """The agents of ``B`` worlds sorted into ``n x n`` cells of side ``W / n`` (one grid per world).

    Cell ``(cx, cy)`` of world ``w`` has id ``w n^2 + cy n + cx``. Dense grids count every cell
    (``counts [B n^2]``); hashed grids only the occupied ones (``keys [U]`` sorted ids, ``counts [U]``),
    so ``n`` may be large (crowded agents) without memory for empty cells.
    """

    flat: Tensor  # [BN, 2] positions
    world: Tensor  # [BN] world of each row
    cell: Tensor  # [BN, 2] int64 cell coordinates (x, y)
    order: Tensor  # [BN] rows sorted by cell id; increasing rows within a cell
    keys: Optional[Tensor]  # hashed: [U] sorted occupied cell ids; dense: None
    counts: Tensor  # agents per cell: [B n^2] dense, [U] hashed
    starts: Tensor  # where each cell's agents start in ``order`` (same shape as counts)
    n: int


def _cell_grid(positions: Tensor, world_size: float, n: int, hashed: bool = False) -> _CellGrid:
    B, N, _ = positions.shape
    flat = positions.reshape(B * N, 2)
    world = torch.arange(B * N, device=positions.device) // N
    cell = torch.floor(flat / (world_size / n)).to(torch.int64).clamp_(0, n - 1)
    cell_id = world * (n * n) + cell[:, 1] * n + cell[:, 0]
    order = torch.argsort(cell_id, stable=True)
    if hashed:
        keys, counts = torch.unique_consecutive(cell_id[order], return_counts=True)
    else:
        keys, counts = None, torch.bincount(cell_id, minlength=B * n * n)
    return _CellGrid(flat, world, cell, order, keys, counts, torch.cumsum(counts, 0) - counts, n)


def _cell_lookup(grid: _CellGrid, cell_ids: Tensor) -> tuple[Tensor, Tensor]:
    """Agent counts and start positions in ``grid.order`` of the cells ``cell_ids`` (any shape)."""
    if grid.keys is None:
        return grid.counts[cell_ids], grid.starts[cell_ids]
    idx = torch.searchsorted(grid.keys, cell_ids).clamp_(max=grid.keys.shape[0] - 1)
    return grid.counts[idx] * (grid.keys[idx] == cell_ids), grid.starts[idx]


def _block_offsets(reach: int) -> list[tuple[int, int]]:
    """``(dx, dy)`` offsets of the ``(2 reach + 1)^2`` cells around a cell (on a torus: distinct cells while
    ``2 reach + 1 <= n``)."""
    axis = range(-reach, reach + 1)
    return [(dx, dy) for dy in axis for dx in axis]


def _row_chunks(per_row: Tensor) -> list[tuple[int, int]]:
    """Consecutive ``[a, b)`` ranges of rows whose ``per_row`` candidate counts sum to at most ``_MAX_CANDIDATES``
    (a row with more gets a range of its own)."""
    R = per_row.shape[0]
    cum = torch.cumsum(per_row, 0)
    if R == 0 or int(cum[-1]) <= _MAX_CANDIDATES:
        return [(0, R)]
    bounds = [0]
    while bounds[-1] < R:
        a = bounds[-1]
        base = int(cum[a - 1]) if a > 0 else 0
        b = int(torch.searchsorted(cum, base + _MAX_CANDIDATES, right=True))
        bounds.append(min(R, max(b, a + 1)))
    return list(zip(bounds[:-1], bounds[1:]))


def _block_candidates(grid: _CellGrid, rows: Tensor, offsets: list[tuple[int, int]], torus: bool):
    """Every agent in the cells at ``offsets`` around each agent of ``rows [R]``, in chunks of rows.

    Yields ``(a, b, pos, cand)``: the chunk holds ``rows[a:b]``; ``cand [M]`` are candidate sender rows
    and ``pos [M]`` (non-decreasing, in ``[a, b)``) says whose: ``rows[pos]``.
    """
    n, device = grid.n, rows.device
    off = torch.tensor(offsets, device=device, dtype=torch.int64)  # [K, 2]
    nc = grid.cell.index_select(0, rows)[:, None, :] + off[None, :, :]  # [R, K, 2]
    if torus:  # offsets are below n: one wrap at most (cheaper than remainder)
        nc = torch.where(nc < 0, nc + n, torch.where(nc >= n, nc - n, nc))
        valid = None
    else:
        valid = ((nc >= 0) & (nc < n)).all(-1)
        nc = nc.clamp(0, n - 1)
    ncid = grid.world.index_select(0, rows)[:, None] * (n * n) + nc[..., 1] * n + nc[..., 0]  # [R, K]
    cnt, start = _cell_lookup(grid, ncid)
    if valid is not None:
        cnt = cnt * valid
    per_row = cnt.sum(1)
    for a, b in _row_chunks(per_row):
        c = cnt[a:b].reshape(-1)
        total = int(c.sum())
        # candidate m of slot s sits at order[start[s] + (m - first candidate of s)]
        shift = start[a:b].reshape(-1) - (torch.cumsum(c, 0) - c)
        slot = torch.repeat_interleave(torch.arange(c.shape[0], device=device), c, output_size=total)
        cand = grid.order.index_select(0, torch.arange(total, device=device) + shift.index_select(0, slot))
        pos = torch.repeat_interleave(torch.arange(a, b, device=device), per_row[a:b], output_size=total)
        yield a, b, pos, cand


def _world_candidates(rows: Tensor, num_agents: int):
    """Every agent of each row's own world as a candidate; chunks as :func:`_block_candidates` yields them."""
    N, device = num_agents, rows.device
    for a, b in _row_chunks(torch.full((rows.shape[0],), N, dtype=torch.int64, device=device)):
        pos = torch.arange(a, b, device=device).repeat_interleave(N)
        cand = (rows[pos] // N) * N + torch.arange(N, device=device).repeat(b - a)
        yield a, b, pos, cand


def _radius_edges_cells(positions: Tensor, radius: float, world_size: float, torus: bool, n: int) -> EdgeList:
    B, N, _ = positions.shape
    grid = _cell_grid(positions, world_size, n)
    rows = torch.arange(B * N, device=positions.device)
    keys = []
    for _, _, recv, cand in _block_candidates(grid, rows, _block_offsets(1), torus):
        d = vector_norm(minimum_image(grid.flat[cand] - grid.flat[recv], world_size, torus))
        keep = (d > 0) & (d < radius)
        keys.append(recv[keep] * (B * N) + cand[keep])
    key, _ = torch.sort(torch.cat(keys))
    receivers, senders = key // (B * N), key % (B * N)
    n_edge = torch.bincount(receivers // N, minlength=B).to(torch.int64)
    return senders, receivers, n_edge


_MAX_KNN_CELLS = 1 << 14  # cells per axis: keeps the side well above the rounding margin of the search
_KNN_CELL_AGENTS_PER_K = 0.375  # agents per cell per neighbour wanted (measured fastest, see docs/swarm.md)


def _knn_grid(positions: Tensor, k: int, world_size: float) -> _CellGrid:
    """A grid with about ``max(0.5, 0.375 k)`` agents per cell, refined (and hashed) where the agents crowd."""
    B, N, _ = positions.shape
    per_cell = max(0.5, _KNN_CELL_AGENTS_PER_K * k)
    n = max(1, math.isqrt(max(1, int(N / per_cell))))  # for agents spread uniformly
    grid = _cell_grid(positions, world_size, n)
    for _ in range(3):
        # mean number of agents in an agent's own cell, itself included (uniform spread: 1 + agents per cell)
        crowding = float((grid.counts * grid.counts).sum()) / (B * N)
        if crowding <= 2.0 * (1.0 + per_cell) or n >= _MAX_KNN_CELLS:
            break
        n = min(_MAX_KNN_CELLS, int(n * math.sqrt(crowding / (1.0 + per_cell))) + 1)
        grid = _cell_grid(positions, world_size, n, hashed=True)
    return grid


_MAX_PADDING = 4  # padded [rows, widest row] selection while it is at most this many times the candidates


def _nearest_in_rows(local: Tensor, cand: Tensor, d: Tensor, num_rows: int, kk: int) -> tuple[Tensor, Tensor]:
    """The ``kk`` smallest ``(d, cand)`` pairs of each row of a flat candidate list: ``cand [R, kk]``, ``d [R, kk]``,
    nearest first (rows with fewer than ``kk``: filled with inf). ``local [M]`` (non-decreasing) is the row.

    Rows padded to the widest one and sorted (by sender, then stably by distance); where a few crowded
    rows would make the padding large, ``kk`` rounds of segment minima instead (the same result).
    """
    big = torch.iinfo(torch.int64).max
    device, M = d.device, d.shape[0]
    size = torch.bincount(local, minlength=num_rows)
    width = max(kk, int(size.max())) if num_rows else kk
    if num_rows * width <= _MAX_PADDING * M + 64 * kk:
        col = torch.arange(M, device=device) - (torch.cumsum(size, 0) - size)[local]
        pc = torch.full((num_rows, width), big, dtype=torch.int64, device=device)
        pd = torch.full((num_rows, width), float("inf"), dtype=d.dtype, device=device)
        pc[local, col] = cand
        pd[local, col] = d
        pc, o = torch.sort(pc, dim=1)
        pd, o2 = torch.sort(pd.gather(1, o), dim=1, stable=True)
        return pc.gather(1, o2)[:, :kk], pd[:, :kk]
    out_c = torch.full((num_rows, kk), big, dtype=torch.int64, device=device)
    out_d = torch.full((num_rows, kk), float("inf"), dtype=d.dtype, device=device)
    d = d.clone()
    for j in range(kk):
        dmin = torch.full((num_rows,), float("inf"), dtype=d.dtype, device=device)
        dmin.scatter_reduce_(0, local, d, "amin")
        at_min = d == dmin[local]
        cmin = torch.full((num_rows,), big, dtype=torch.int64, device=device)
        cmin.scatter_reduce_(0, local, torch.where(at_min, cand, big), "amin")
        out_d[:, j], out_c[:, j] = dmin, cmin
        d.masked_fill_(at_min & (cand == cmin[local]), float("inf"))
    return out_c, out_d


def knn_neighbors(positions: Tensor, k: int, world_size: float, torus: bool) -> tuple[Tensor, Tensor]:
    """Each agent's ``kk = min(k, N - 1)`` nearest other agents by a cell-list ring search, for positions ``[B, N, 2]``.

    Returns ``index [B, N, kk]`` (agent indices within the world, nearest first; equal distances:
    lower index first) and ``distance [B, N, kk]`` (world units, minimum image; the numbers of
    :func:`swarm.pairwise_distances`, bit for bit). Coincident agents count (distance 0); an agent
    never lists itself. Exact: the result of sorting every row of the ``[N, N]`` distance matrix by
    (distance, index), found in ``O(N k)`` work for spread-out agents (see the module docstring).
    """
    B, N, _ = positions.shape
    kk = min(int(k), N - 1)
    device = positions.device
    if kk <= 0:
        return torch.zeros(B, N, 0, dtype=torch.int64, device=device), positions.new_zeros(B, N, 0)
    grid = _knn_grid(positions, kk, world_size)
    n, side = grid.n, world_size / grid.n
    flat = grid.flat
    # How far each agent is inside its cell: an agent outside the block of cells `reach` around it is
    # at least reach * side + inside away. Cell assignment and distances round to a few ulps of W; the
    # margin covers that (at worst the search goes one ring further).
    low = flat - grid.cell.to(flat.dtype) * side
    inside = torch.minimum(low, side - low).amin(-1) - 64 * torch.finfo(flat.dtype).eps * world_size
    senders = torch.empty(B * N, kk, dtype=torch.int64, device=device)
    distances = positions.new_empty(B * N, kk)
    rows = torch.arange(B * N, device=device)
    reach = 1
    while rows.numel() > 0:
        # The whole world instead of a block once the block would cover the grid or hold more cells than agents.
        whole = (2 * reach + 1) ** 2 >= N or (2 * reach + 1 >= n if torus else reach >= n - 1)
        chunks = _world_candidates(rows, N) if whole else _block_candidates(grid, rows, _block_offsets(reach), torus)
        pending = []
        for a, b, pos, cand in chunks:
            recv = rows.index_select(0, pos)
            d = vector_norm(minimum_image(flat.index_select(0, cand) - flat.index_select(0, recv), world_size, torus))
            keep = cand != recv
            if not whole:  # only candidates nearer than anything outside the block can be certain neighbours
                keep &= d < (reach * side + inside[recv])
            local, cand, d = pos[keep] - a, cand[keep], d[keep]
            found = torch.bincount(local, minlength=b - a) >= kk
            c, dk = _nearest_in_rows(local, cand, d, b - a, kk)
            chunk_rows = rows[a:b]
            senders[chunk_rows[found]] = c[found]
            distances[chunk_rows[found]] = dk[found]
            pending.append(chunk_rows[~found])
        rows = torch.cat(pending)
        reach += max(1, reach // 2)
    local = senders - (torch.arange(B * N, device=device) // N * N)[:, None]
    return local.view(B, N, kk), distances.view(B, N, kk)


def knn_uses_cell_list(num_agents: int, method: str = "auto", cell_min_agents: int = 256) -> bool:
    """Whether :func:`knn_edges` takes the cell-list path for these settings (else the dense one)."""
    if method not in KNN_METHODS:
        raise ValueError(f"knn method: expected one of {KNN_METHODS}, got {method!r}")
    return method == "cells" or (method == "auto" and num_agents >= cell_min_agents)


def knn_edges(
    positions: Tensor, k: int, world_size: float, torus: bool, method: str = "auto", cell_min_agents: int = 256
) -> EdgeList:
    """kNN graph for positions ``[B, N, 2]``: each agent receives from its ``min(k, N - 1)`` nearest others.

    Directed (``j`` may see ``i`` without ``i`` seeing ``j``). Edges are grouped by receiver,
    senders ordered nearest first. Returns ``senders [E]``, ``receivers [E]``, ``n_edge [B]``
    with ``E = B N min(k, N - 1)``.

    ``method``: ``"dense"`` (all ``N^2`` distances, ``torch.topk``: equal distances in any order),
    ``"cells"`` (:func:`knn_neighbors`, a ring search on a cell list: equal distances by sender index)
    or ``"auto"`` (cells for ``N >= cell_min_agents``). Both give the same neighbours up to the order
    of (and, at the k-th place, the choice among) exactly equal distances.
    """
    if not knn_uses_cell_list(positions.shape[1], method, cell_min_agents):
        return knn_edges_from_distances(pairwise_distances(positions, world_size, torus), k, inplace=True)
    return knn_edges_from_neighbors(knn_neighbors(positions, k, world_size, torus)[0])


def knn_edges_from_neighbors(index: Tensor) -> EdgeList:
    """:func:`knn_edges` from a neighbour table ``index [B, N, kk]`` (agent indices within each world, as
    :func:`knn_neighbors` returns): edge ``index[b, i, m] -> i``, grouped by receiver in the table's order."""
    B, N, kk = index.shape
    base = (torch.arange(B, device=index.device) * N)[:, None, None]
    senders = (index + base).reshape(-1)
    receivers = (torch.arange(N, device=index.device)[None, :, None] + base).expand(B, N, kk).reshape(-1)
    return senders, receivers, torch.full((B,), N * kk, dtype=torch.int64, device=index.device)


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
    """:func:`bipartite_edges` on precomputed distances ``d [B, N_dst, M_src]``.

    ``d[b, i, m]`` is the distance from source ``m`` to receiver ``i``.
    """
    B, N, M = d.shape
    active = torch.ones(B, 1, M, dtype=torch.bool, device=d.device) if src_active is None else src_active[:, None, :]
    if culling is None:
        mask = active.expand(B, N, M)
    elif culling == "radius":
        if radius is None:
            raise ValueError("radius: needed with culling='radius', got None")
        mask = (d < radius) & active
    elif culling == "knn":
        if k is None:
            raise ValueError("k: needed with culling='knn', got None")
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
