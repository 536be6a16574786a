"""Permutations of graph containers: nodes within graphs, edges within graphs, whole graphs.

Convention (the same everywhere in the kit): a permutation ``perm`` is a ``[R]`` int64 tensor and
the permuted container has ``new_rows = old_rows[perm]``, i.e. new row ``i`` is old row
``perm[i]``. Node permutations relabel ``senders``/``receivers`` so the graph is the same graph;
a module that is permutation equivariant satisfies ``module(permute_nodes(g, p)).nodes ==
module(g).nodes[p]``.

Node and edge permutations must keep every row inside its own graph (the batch layout stores
graph after graph): ``node_graph_index()[perm] == node_graph_index()``. The random ones drawn
here always do. For a :class:`~graphblocks.HeteroGraphsTuple` a node permutation is a mapping
``{node_type: [N_t]}`` and an edge permutation a mapping ``{edge_type: [E_r]}``; types left out
keep their order.

``perm`` arguments also accept ``None`` (a fresh random permutation from torch's global RNG) or
a ``torch.Generator`` (a random permutation drawn from it); to know the permutation that was
used, draw it first with :func:`random_node_permutation` / :func:`random_edge_permutation` /
:func:`random_graph_permutation` and pass it.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Optional, TypeVar, Union

import torch
from torch import Tensor

from ..graphs import AnyGraph, EdgeType, GraphsTuple, HeteroGraphsTuple

__all__ = [
    "Permutation",
    "permute_edges",
    "permute_nodes",
    "random_edge_permutation",
    "random_graph_permutation",
    "random_node_permutation",
    "shuffle_graphs",
]

#: ``[R]`` int64 tensor, a ``{type: tensor}`` mapping for hetero containers, a generator or ``None``.
Permutation = Union[None, torch.Generator, Tensor, Mapping[Any, Tensor]]

_K = TypeVar("_K")  # a node type or an edge type


# ----------------------------------------------------------------------------- helpers


def _within_segments(counts: Tensor, generator: Optional[torch.Generator]) -> Tensor:
    """``[sum(counts)]`` random permutation that keeps each row inside its segment."""
    counts_cpu = counts.detach().cpu()
    total = int(counts_cpu.sum()) if counts_cpu.numel() else 0
    if total == 0:
        return torch.zeros(0, dtype=torch.int64, device=counts.device)
    segment = torch.repeat_interleave(torch.arange(counts_cpu.shape[0]), counts_cpu)
    # Sorting (segment, random key) lexicographically permutes within segments.
    keys = torch.rand(total, generator=generator)
    order = torch.argsort(segment.to(torch.float64) * 2.0 + keys.to(torch.float64), stable=True)
    return order.to(counts.device)


def _inverse(perm: Tensor) -> Tensor:
    inv = torch.empty_like(perm)
    inv[perm] = torch.arange(perm.shape[0], device=perm.device)
    return inv


def _check_perm(field: str, perm: object, counts: Tensor) -> Tensor:
    """A valid within-segment permutation as an int64 tensor on the counts' device, or ValueError."""
    total = int(counts.sum()) if counts.numel() else 0
    if not isinstance(perm, Tensor):
        try:
            perm = torch.as_tensor(perm, dtype=torch.int64)
        except Exception as e:  # noqa: BLE001 - re-raised with the field name
            raise ValueError(
                f"{field}: expected a 1-d int64 permutation tensor, got {type(perm).__name__} ({e})"
            ) from None
    if perm.dtype != torch.int64 or perm.dim() != 1 or perm.shape[0] != total:
        raise ValueError(
            f"{field}: expected an int64 permutation of shape [{total}], "
            f"got dtype {perm.dtype} shape {tuple(perm.shape)}"
        )
    perm = perm.to(counts.device)
    if total and not torch.equal(torch.sort(perm).values, torch.arange(total, device=perm.device)):
        raise ValueError(f"{field}: expected a permutation of 0..{total - 1}, got {perm.tolist()}")
    segment = torch.repeat_interleave(torch.arange(counts.shape[0], device=counts.device), counts)
    moved = segment[perm] != segment
    if bool(moved.any()):
        i = int(moved.nonzero()[0])
        raise ValueError(
            f"{field}: a permutation must keep rows inside their own graph; new row {i} takes old row "
            f"{int(perm[i])} of graph {int(segment[perm[i]])} but row {i} is in graph {int(segment[i])}"
        )
    return perm


def _resolve(field: str, perm: Permutation, counts: Tensor) -> Tensor:
    if perm is None or isinstance(perm, torch.Generator):
        return _within_segments(counts, perm)
    return _check_perm(field, perm, counts)


def _resolve_mapping(
    field: str, perm: Permutation, counts: Mapping[_K, Tensor], coerce: Optional[Callable[[Any], _K]] = None
) -> dict[_K, Tensor]:
    """Per-type permutations for hetero containers (types left out: identity)."""
    if perm is None or isinstance(perm, torch.Generator):
        return {k: _within_segments(c, perm) for k, c in counts.items()}
    if not isinstance(perm, Mapping):
        raise ValueError(f"{field}: expected a mapping per type for a HeteroGraphsTuple, got {type(perm).__name__}")
    out: dict[_K, Tensor] = {}
    for key, p in perm.items():
        k = coerce(key) if coerce is not None else key
        if k not in counts:
            raise ValueError(f"{field}: unknown type {key!r}; the graph has {sorted(map(str, counts))}")
        out[k] = _check_perm(f"{field}[{k}]", p, counts[k])
    for k, c in counts.items():
        if k not in out:
            out[k] = torch.arange(int(c.sum()) if c.numel() else 0, device=c.device)
    return out


def _take(t: Optional[Tensor], perm: Tensor) -> Optional[Tensor]:
    return None if t is None else t.index_select(0, perm)


# ----------------------------------------------------------------------------- random permutations


def random_node_permutation(
    graph: AnyGraph, generator: Optional[torch.Generator] = None
) -> Union[Tensor, dict[str, Tensor]]:
    """A random node permutation within graphs: ``[N]``, or ``{node_type: [N_t]}`` for hetero."""
    if isinstance(graph, HeteroGraphsTuple):
        return {t: _within_segments(c, generator) for t, c in graph.n_node.items()}
    return _within_segments(graph.n_node, generator)


def random_edge_permutation(
    graph: AnyGraph, generator: Optional[torch.Generator] = None
) -> Union[Tensor, dict[EdgeType, Tensor]]:
    """A random edge permutation within graphs: ``[E]``, or ``{edge_type: [E_r]}`` for hetero."""
    if isinstance(graph, HeteroGraphsTuple):
        return {et: _within_segments(c, generator) for et, c in graph.n_edge.items()}
    return _within_segments(graph.n_edge, generator)


def random_graph_permutation(graph: AnyGraph, generator: Optional[torch.Generator] = None) -> Tensor:
    """A random ``[G]`` permutation of the graphs of a batch (for :func:`shuffle_graphs`)."""
    return torch.randperm(graph.num_graphs, generator=generator).to(graph.device)


# ----------------------------------------------------------------------------- permute


def permute_nodes(graph: AnyGraph, perm: Permutation = None) -> AnyGraph:
    """Reorder the nodes inside each graph: new node ``i`` is old node ``perm[i]``.

    Args:
        graph: a :class:`GraphsTuple` or :class:`HeteroGraphsTuple`.
        perm: ``[N]`` int64 permutation (``{node_type: [N_t]}`` for hetero, types left out keep
            their order), a ``torch.Generator`` or ``None`` (random). It must keep every node in
            its own graph.

    Returns:
        The same graphs with ``nodes`` rows reordered and ``senders``/``receivers`` relabelled;
        edges, globals and counts are unchanged. Raises ``ValueError`` for a bad ``perm``.
    """
    if isinstance(graph, HeteroGraphsTuple):
        perms = _resolve_mapping("perm", perm, graph.n_node)
        inverse = {t: _inverse(p) for t, p in perms.items()}
        nodes = {t: _take(graph.nodes.get(t), perms[t]) for t in graph.node_types if t in graph.nodes}
        return HeteroGraphsTuple(
            nodes=nodes,
            n_node=dict(graph.n_node),
            edges=dict(graph.edges),
            senders={et: inverse[et.src][s] for et, s in graph.senders.items()},
            receivers={et: inverse[et.dst][r] for et, r in graph.receivers.items()},
            n_edge=dict(graph.n_edge),
            globals=graph.globals,
        )
    p = _resolve("perm", perm, graph.n_node)
    inv = _inverse(p)
    return GraphsTuple(
        nodes=_take(graph.nodes, p),
        edges=graph.edges,
        senders=inv[graph.senders],
        receivers=inv[graph.receivers],
        globals=graph.globals,
        n_node=graph.n_node,
        n_edge=graph.n_edge,
    )


def permute_edges(graph: AnyGraph, perm: Permutation = None) -> AnyGraph:
    """Reorder the edges inside each graph: new edge ``k`` is old edge ``perm[k]``.

    ``perm``: ``[E]`` int64 (``{edge_type: [E_r]}`` for hetero), a generator or ``None``; it must
    keep every edge in its own graph. ``edges``, ``senders`` and ``receivers`` are reordered
    together; nodes, globals and counts are unchanged.
    """
    if isinstance(graph, HeteroGraphsTuple):
        perms = _resolve_mapping("perm", perm, graph.n_edge, coerce=EdgeType.coerce)
        return HeteroGraphsTuple(
            nodes=dict(graph.nodes),
            n_node=dict(graph.n_node),
            edges={et: _take(e, perms[et]) for et, e in graph.edges.items()},
            senders={et: s[perms[et]] for et, s in graph.senders.items()},
            receivers={et: r[perms[et]] for et, r in graph.receivers.items()},
            n_edge=dict(graph.n_edge),
            globals=graph.globals,
        )
    p = _resolve("perm", perm, graph.n_edge)
    return GraphsTuple(
        nodes=graph.nodes,
        edges=_take(graph.edges, p),
        senders=graph.senders[p],
        receivers=graph.receivers[p],
        globals=graph.globals,
        n_node=graph.n_node,
        n_edge=graph.n_edge,
    )


def _graph_order(counts: Tensor, perm: Tensor) -> Tensor:
    """Row order that lists the rows of graph ``perm[0]``, then of ``perm[1]``, ..."""
    counts_l = counts.tolist()
    starts = [0]
    for c in counts_l[:-1]:
        starts.append(starts[-1] + c)
    pieces = [torch.arange(starts[g], starts[g] + counts_l[g]) for g in perm.tolist()]
    order = torch.cat(pieces) if pieces else torch.zeros(0, dtype=torch.int64)
    return order.to(counts.device)


def shuffle_graphs(graph: AnyGraph, perm: Union[None, torch.Generator, Tensor] = None) -> AnyGraph:
    """Reorder whole graphs in the batch: new graph ``i`` is old graph ``perm[i]``.

    ``perm``: ``[G]`` int64 permutation, a generator or ``None`` (random). Every field moves:
    node and edge rows graph by graph, ``globals``, ``n_node``, ``n_edge``, and edge indices are
    relabelled. A module that treats graphs independently satisfies
    ``module(shuffle_graphs(g, p)) == shuffle_graphs(module(g), p)``.
    """
    G = graph.num_graphs
    if perm is None or isinstance(perm, torch.Generator):
        p = torch.randperm(G, generator=perm).to(graph.device)
    else:
        # One segment of G rows: any permutation of the graphs is allowed.
        p = _check_perm("perm", perm, torch.tensor([G], dtype=torch.int64, device=graph.device))
    globals_ = _take(graph.globals, p)
    if isinstance(graph, HeteroGraphsTuple):
        node_order = {t: _graph_order(c, p) for t, c in graph.n_node.items()}
        edge_order = {et: _graph_order(c, p) for et, c in graph.n_edge.items()}
        inverse = {t: _inverse(o) for t, o in node_order.items()}
        return HeteroGraphsTuple(
            nodes={t: _take(x, node_order[t]) for t, x in graph.nodes.items()},
            n_node={t: c[p] for t, c in graph.n_node.items()},
            edges={et: _take(e, edge_order[et]) for et, e in graph.edges.items()},
            senders={et: inverse[et.src][s[edge_order[et]]] for et, s in graph.senders.items()},
            receivers={et: inverse[et.dst][r[edge_order[et]]] for et, r in graph.receivers.items()},
            n_edge={et: c[p] for et, c in graph.n_edge.items()},
            globals=globals_,
        )
    rows = _graph_order(graph.n_node, p)
    edge_rows = _graph_order(graph.n_edge, p)
    inv = _inverse(rows)
    return GraphsTuple(
        nodes=_take(graph.nodes, rows),
        edges=_take(graph.edges, edge_rows),
        senders=inv[graph.senders[edge_rows]],
        receivers=inv[graph.receivers[edge_rows]],
        globals=globals_,
        n_node=graph.n_node[p],
        n_edge=graph.n_edge[p],
    )
