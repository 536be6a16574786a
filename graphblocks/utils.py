"""Batching, slicing, padding and conversion of graph containers.

Each function takes a :class:`~graphblocks.GraphsTuple` or a :class:`~graphblocks.HeteroGraphsTuple`.

- ``batch([g_1, ..., g_k])``: one container with all graphs, features concatenated and edge
  indices offset (graph_nets layout). ``unbatch(g)`` is its inverse: a list of one-graph containers.
- ``get_graph(g, i)`` / ``get_graph(g, slice(a, b))``: the graphs ``i`` or ``a..b-1`` as a container.
- ``pad(g, num_nodes, num_edges, num_graphs)`` adds padding nodes, edges and graphs so every
  batch has the same static shapes (torch.compile, CUDA graphs); it returns a :class:`Padded`
  holding the padded graph and boolean masks of the real rows. ``unpad(padded)`` removes them.
- ``from_data_dicts`` / ``to_data_dicts``: lists of plain dicts of arrays, one dict per graph.
"""

from __future__ import annotations

from typing import Any, Mapping, NamedTuple, Optional, Sequence, Union

import torch
from torch import Tensor

from .graphs import AnyGraph, EdgeType, GraphsTuple, GraphValidationError, HeteroGraphsTuple

__all__ = ["Padded", "batch", "from_data_dicts", "get_graph", "pad", "to_data_dicts", "unbatch", "unpad"]


# ----------------------------------------------------------------------------- batch


def _cat_optional(field: str, values: Sequence[Optional[Tensor]]) -> Optional[Tensor]:
    present = [v is not None for v in values]
    if not any(present):
        return None
    if not all(present):
        missing = [i for i, p in enumerate(present) if not p]
        raise GraphValidationError(f"{field}: expected every graph to have it or none, graphs {missing} have None")
    widths = {v.shape[1] for v in values}  # type: ignore[union-attr]
    if len(widths) != 1:
        raise GraphValidationError(f"{field}: expected the same feature width in every graph, got {sorted(widths)}")
    return torch.cat(list(values), dim=0)  # type: ignore[arg-type]


def _offsets(counts: Sequence[int], device: torch.device) -> list[int]:
    out, total = [], 0
    for c in counts:
        out.append(total)
        total += c
    return out


def _batch_homogeneous(graphs: Sequence[GraphsTuple]) -> GraphsTuple:
    node_offsets = _offsets([g.num_nodes for g in graphs], graphs[0].device)
    return GraphsTuple(
        nodes=_cat_optional("nodes", [g.nodes for g in graphs]),
        edges=_cat_optional("edges", [g.edges for g in graphs]),
        globals=_cat_optional("globals", [g.globals for g in graphs]),
        senders=torch.cat([g.senders + o for g, o in zip(graphs, node_offsets)]),
        receivers=torch.cat([g.receivers + o for g, o in zip(graphs, node_offsets)]),
        n_node=torch.cat([g.n_node for g in graphs]),
        n_edge=torch.cat([g.n_edge for g in graphs]),
    )


def _same_types(graphs: Sequence[HeteroGraphsTuple]) -> None:
    first = graphs[0]
    for i, g in enumerate(graphs[1:], 1):
        if set(g.node_types) != set(first.node_types):
            raise GraphValidationError(f"n_node: graph {i} has node types {sorted(g.node_types)}, graph 0 {sorted(first.node_types)}")
        if set(g.edge_types) != set(first.edge_types):
            raise GraphValidationError(
                f"n_edge: graph {i} has edge types {sorted(map(str, g.edge_types))}, graph 0 {sorted(map(str, first.edge_types))}"
            )


def _batch_hetero(graphs: Sequence[HeteroGraphsTuple]) -> HeteroGraphsTuple:
    _same_types(graphs)
    first = graphs[0]
    offsets = {t: _offsets([g.num_nodes[t] for g in graphs], first.device) for t in first.node_types}
    senders, receivers = {}, {}
    for et in first.edge_types:
        senders[et] = torch.cat([g.senders[et] + o for g, o in zip(graphs, offsets[et.src])])
        receivers[et] = torch.cat([g.receivers[et] + o for g, o in zip(graphs, offsets[et.dst])])
    return HeteroGraphsTuple(
        nodes={t: _cat_optional(f"nodes[{t!r}]", [g.nodes.get(t) for g in graphs]) for t in first.node_types},
        n_node={t: torch.cat([g.n_node[t] for g in graphs]) for t in first.node_types},
        edges={et: _cat_optional(f"edges[{et}]", [g.edges.get(et) for g in graphs]) for et in first.edge_types},
        senders=senders,
        receivers=receivers,
        n_edge={et: torch.cat([g.n_edge[et] for g in graphs]) for et in first.edge_types},
        globals=_cat_optional("globals", [g.globals for g in graphs]),
    )


def batch(graphs: Sequence[AnyGraph]) -> AnyGraph:
    """Concatenate containers (each holding one or more graphs) into one batch.

    All inputs must be of one kind and agree on which fields are ``None`` and on feature widths
    (and, for heterogeneous graphs, on node and edge types).
    """
    graphs = list(graphs)
    if not graphs:
        raise GraphValidationError("graphs: expected at least one container to batch, got none")
    kinds = {type(g) for g in graphs}
    if len(kinds) != 1 or not kinds <= {GraphsTuple, HeteroGraphsTuple}:
        raise GraphValidationError(
            f"graphs: expected all GraphsTuple or all HeteroGraphsTuple, got {sorted(k.__name__ for k in kinds)}"
        )
    if isinstance(graphs[0], GraphsTuple):
        return _batch_homogeneous(graphs)  # type: ignore[arg-type]
    return _batch_hetero(graphs)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- slicing


def _graph_range(index: Union[int, slice], num_graphs: int) -> tuple[int, int]:
    if isinstance(index, slice):
        start, stop, step = index.indices(num_graphs)
        if step != 1:
            raise GraphValidationError(f"index: expected a slice with step 1, got step {step}")
        return start, max(start, stop)
    if not isinstance(index, int) or isinstance(index, bool):
        raise GraphValidationError(f"index: expected an int or a slice, got {type(index).__name__}")
    if not -num_graphs <= index < num_graphs:
        raise GraphValidationError(f"index: expected a graph index in [{-num_graphs}, {num_graphs}), got {index}")
    index %= num_graphs
    return index, index + 1


def _row_range(counts: Tensor, a: int, b: int) -> tuple[int, int]:
    cum = torch.cat([counts.new_zeros(1), torch.cumsum(counts, 0)])
    return int(cum[a]), int(cum[b])


def _slice_rows(t: Optional[Tensor], lo: int, hi: int) -> Optional[Tensor]:
    return None if t is None else t[lo:hi]


def get_graph(graph: AnyGraph, index: Union[int, slice]) -> AnyGraph:
    """The graphs ``index`` (an int, or a slice with step 1) of a batch, as a container."""
    a, b = _graph_range(index, graph.num_graphs)
    if isinstance(graph, GraphsTuple):
        n_lo, n_hi = _row_range(graph.n_node, a, b)
        e_lo, e_hi = _row_range(graph.n_edge, a, b)
        return GraphsTuple(
            nodes=_slice_rows(graph.nodes, n_lo, n_hi),
            edges=_slice_rows(graph.edges, e_lo, e_hi),
            globals=_slice_rows(graph.globals, a, b),
            senders=graph.senders[e_lo:e_hi] - n_lo,
            receivers=graph.receivers[e_lo:e_hi] - n_lo,
            n_node=graph.n_node[a:b],
            n_edge=graph.n_edge[a:b],
        )
    node_rows = {t: _row_range(graph.n_node[t], a, b) for t in graph.node_types}
    edge_rows = {et: _row_range(graph.n_edge[et], a, b) for et in graph.edge_types}
    return HeteroGraphsTuple(
        nodes={t: _slice_rows(graph.nodes.get(t), *node_rows[t]) for t in graph.node_types},
        n_node={t: graph.n_node[t][a:b] for t in graph.node_types},
        edges={et: _slice_rows(graph.edges.get(et), *edge_rows[et]) for et in graph.edge_types},
        senders={et: graph.senders[et][slice(*edge_rows[et])] - node_rows[et.src][0] for et in graph.edge_types},
        receivers={et: graph.receivers[et][slice(*edge_rows[et])] - node_rows[et.dst][0] for et in graph.edge_types},
        n_edge={et: graph.n_edge[et][a:b] for et in graph.edge_types},
        globals=_slice_rows(graph.globals, a, b),
    )


def unbatch(graph: AnyGraph) -> list[AnyGraph]:
    """Split a batch into a list of one-graph containers (the inverse of :func:`batch`)."""
    return [get_graph(graph, i) for i in range(graph.num_graphs)]


# ----------------------------------------------------------------------------- padding


class Padded(NamedTuple):
    """A padded batch and boolean masks of its real rows (a NamedTuple, so a pytree too).

    ``graph``: the padded container. ``graph_mask [G']``; ``node_mask [N']`` (a mapping per node
    type for hetero graphs); ``edge_mask [E']`` (a mapping per edge type). ``True`` marks real rows;
    padding rows come after all real rows. ``num_graphs``: the number of real graphs.
    """

    graph: AnyGraph
    graph_mask: Tensor
    node_mask: Union[Tensor, Mapping[str, Tensor]]
    edge_mask: Union[Tensor, Mapping[EdgeType, Tensor]]
    num_graphs: int


def _pad_rows(t: Optional[Tensor], extra: int) -> Optional[Tensor]:
    return None if t is None else torch.cat([t, t.new_zeros((extra,) + tuple(t.shape[1:]))])


def _mask(real: int, total: int, device: torch.device) -> Tensor:
    return torch.arange(total, device=device) < real


def _padding_counts(real_graphs: int, extra_rows: int, total_graphs: int, device: torch.device) -> Tensor:
    """Counts of the padding graphs: every padding row goes to the first padding graph."""
    counts = torch.zeros(total_graphs - real_graphs, dtype=torch.int64, device=device)
    counts[0] = extra_rows
    return counts


def _check_budget(field: str, have: int, budget: int) -> int:
    if budget < have:
        raise GraphValidationError(f"{field}: padding target {budget} is smaller than the {have} rows in the batch")
    return budget - have


def pad(
    graph: AnyGraph,
    num_nodes: Union[int, Mapping[str, int]],
    num_edges: Union[int, Mapping[Any, int]],
    num_graphs: Optional[int] = None,
) -> Padded:
    """Pad ``graph`` to exactly ``num_nodes`` nodes, ``num_edges`` edges and ``num_graphs`` graphs.

    Padding goes into padding graphs appended after the real ones (at least one; ``num_graphs``
    defaults to ``graph.num_graphs + 1``): the first padding graph holds every padding node and
    edge, its edges are self-loops on its first padding node, features are zeros. Padding edges
    need at least one padding node (of their sender's and receiver's types). For hetero graphs
    ``num_nodes`` maps node type to rows and ``num_edges`` edge type to rows.
    """
    if num_graphs is None:
        num_graphs = graph.num_graphs + 1
    if num_graphs <= graph.num_graphs:
        raise GraphValidationError(
            f"num_graphs: expected more than the {graph.num_graphs} real graphs (room for a padding graph), got {num_graphs}"
        )
    G, device = graph.num_graphs, graph.device
    extra_graphs = num_graphs - G
    graph_mask = _mask(G, num_graphs, device)
    if isinstance(graph, GraphsTuple):
        if not isinstance(num_nodes, int) or not isinstance(num_edges, int):
            raise GraphValidationError("num_nodes/num_edges: expected ints for a GraphsTuple")
        extra_nodes = _check_budget("num_nodes", graph.num_nodes, num_nodes)
        extra_edges = _check_budget("num_edges", graph.num_edges, num_edges)
        if extra_edges and not extra_nodes:
            raise GraphValidationError("num_nodes: padding edges need at least one padding node; raise num_nodes")
        loop = torch.full((extra_edges,), graph.num_nodes, dtype=torch.int64, device=device)
        padded = GraphsTuple(
            nodes=_pad_rows(graph.nodes, extra_nodes),
            edges=_pad_rows(graph.edges, extra_edges),
            globals=_pad_rows(graph.globals, extra_graphs),
            senders=torch.cat([graph.senders, loop]),
            receivers=torch.cat([graph.receivers, loop]),
            n_node=torch.cat([graph.n_node, _padding_counts(G, extra_nodes, num_graphs, device)]),
            n_edge=torch.cat([graph.n_edge, _padding_counts(G, extra_edges, num_graphs, device)]),
        )
        return Padded(padded, graph_mask, _mask(graph.num_nodes, num_nodes, device),
                      _mask(graph.num_edges, num_edges, device), G)

    if not isinstance(num_nodes, Mapping) or not isinstance(num_edges, Mapping):
        raise GraphValidationError("num_nodes/num_edges: expected mappings per node type / edge type for a HeteroGraphsTuple")
    edge_budget = {EdgeType.coerce(k): v for k, v in num_edges.items()}
    for name, budget, types in (("num_nodes", num_nodes, graph.node_types), ("num_edges", edge_budget, graph.edge_types)):
        if set(budget) != set(types):
            raise GraphValidationError(f"{name}: expected a target for exactly the types {sorted(map(str, types))}, got {sorted(map(str, budget))}")
    extra_nodes = {t: _check_budget(f"num_nodes[{t!r}]", graph.num_nodes[t], num_nodes[t]) for t in graph.node_types}
    nodes, n_node, node_mask = {}, {}, {}
    for t in graph.node_types:
        nodes[t] = _pad_rows(graph.nodes.get(t), extra_nodes[t])
        n_node[t] = torch.cat([graph.n_node[t], _padding_counts(G, extra_nodes[t], num_graphs, device)])
        node_mask[t] = _mask(graph.num_nodes[t], num_nodes[t], device)
    edges, senders, receivers, n_edge, edge_mask = {}, {}, {}, {}, {}
    for et in graph.edge_types:
        extra = _check_budget(f"num_edges[{et}]", graph.num_edges[et], edge_budget[et])
        if extra and not (extra_nodes[et.src] and extra_nodes[et.dst]):
            raise GraphValidationError(
                f"num_nodes: padding edges of {et} need a padding node of types {et.src!r} and {et.dst!r}"
            )
        edges[et] = _pad_rows(graph.edges.get(et), extra)
        senders[et] = torch.cat([graph.senders[et], torch.full((extra,), graph.num_nodes[et.src], dtype=torch.int64, device=device)])
        receivers[et] = torch.cat([graph.receivers[et], torch.full((extra,), graph.num_nodes[et.dst], dtype=torch.int64, device=device)])
        n_edge[et] = torch.cat([graph.n_edge[et], _padding_counts(G, extra, num_graphs, device)])
        edge_mask[et] = _mask(graph.num_edges[et], edge_budget[et], device)
    padded_h = HeteroGraphsTuple(nodes=nodes, n_node=n_node, edges=edges, senders=senders, receivers=receivers,
                                 n_edge=n_edge, globals=_pad_rows(graph.globals, extra_graphs))
    return Padded(padded_h, graph_mask, node_mask, edge_mask, G)


def unpad(padded: Padded) -> AnyGraph:
    """The real graphs of a :class:`Padded` batch (padding graphs come last)."""
    return get_graph(padded.graph, slice(0, padded.num_graphs))


# ----------------------------------------------------------------------------- data dicts


def _tensor(field: str, value: Any, dtype: Optional[torch.dtype] = None) -> Optional[Tensor]:
    if value is None:
        return None
    try:
        t = torch.as_tensor(value)
    except Exception as e:  # noqa: BLE001 - re-raised with the field name
        raise GraphValidationError(f"{field}: expected an array-like, got {type(value).__name__} ({e})") from None
    if dtype is not None:
        t = t.to(dtype)
    elif not t.is_floating_point():
        t = t.to(torch.get_default_dtype())
    return t


def _globals_row(value: Any) -> Optional[Tensor]:
    g = _tensor("globals", value)
    return None if g is None else g.reshape(1, -1)


def _count(field: str, explicit: Any, rows: Optional[Tensor]) -> Tensor:
    if explicit is not None:
        return torch.as_tensor(explicit, dtype=torch.int64).reshape(1)
    if rows is None:
        raise GraphValidationError(f"{field}: give it (an int) when the features are None")
    return torch.tensor([rows.shape[0]], dtype=torch.int64)


def _index(field: str, value: Any) -> Tensor:
    t = torch.as_tensor([] if value is None else value, dtype=torch.int64)
    return t.reshape(-1)


def from_data_dicts(dicts: Sequence[Mapping[str, Any]]) -> AnyGraph:
    """Build a batch from one dict per graph.

    Homogeneous keys: ``nodes [n, Fn]``, ``edges [e, Fe]``, ``senders [e]``, ``receivers [e]``,
    ``globals [Fg]`` (any of them may be missing or ``None``), and optional ``n_node``/``n_edge``
    (needed when the features are ``None``). A dict whose ``nodes``, ``edges``, ``senders`` or
    ``receivers`` is a mapping (keyed by node type / edge type) builds a :class:`HeteroGraphsTuple`
    the same way, with ``n_node``/``n_edge`` mappings where features are absent.
    Arrays may be numpy arrays, lists or tensors; integer features become the default float dtype.
    """
    dicts = list(dicts)
    if not dicts:
        raise GraphValidationError("dicts: expected at least one graph dict")
    graphs = []
    for i, d in enumerate(dicts):
        unknown = set(d) - {"nodes", "edges", "senders", "receivers", "globals", "n_node", "n_edge"}
        if unknown:
            raise GraphValidationError(f"dicts[{i}]: unknown key(s) {sorted(unknown)}")
        hetero = any(isinstance(d.get(k), Mapping) for k in ("nodes", "edges", "senders", "receivers", "n_node", "n_edge"))
        graphs.append(_hetero_from_dict(d) if hetero else _homogeneous_from_dict(d))
    return batch(graphs)


def _homogeneous_from_dict(d: Mapping[str, Any]) -> GraphsTuple:
    nodes, edges = _tensor("nodes", d.get("nodes")), _tensor("edges", d.get("edges"))
    senders, receivers = _index("senders", d.get("senders")), _index("receivers", d.get("receivers"))
    n_edge = _count("n_edge", d.get("n_edge"), edges if edges is not None else senders.reshape(-1, 1))
    return GraphsTuple(nodes=nodes, edges=edges, senders=senders, receivers=receivers,
                       globals=_globals_row(d.get("globals")), n_node=_count("n_node", d.get("n_node"), nodes),
                       n_edge=n_edge)


def _hetero_from_dict(d: Mapping[str, Any]) -> HeteroGraphsTuple:
    nodes = {t: _tensor(f"nodes[{t!r}]", v) for t, v in (d.get("nodes") or {}).items()}
    counts = dict(d.get("n_node") or {})
    node_types = list(dict.fromkeys(list(nodes) + list(counts)))
    n_node = {t: _count(f"n_node[{t!r}]", counts.get(t), nodes.get(t)) for t in node_types}
    senders = {EdgeType.coerce(k): _index(f"senders[{k}]", v) for k, v in (d.get("senders") or {}).items()}
    receivers = {EdgeType.coerce(k): _index(f"receivers[{k}]", v) for k, v in (d.get("receivers") or {}).items()}
    edges = {EdgeType.coerce(k): _tensor(f"edges[{k}]", v) for k, v in (d.get("edges") or {}).items()}
    edge_counts = {EdgeType.coerce(k): v for k, v in (d.get("n_edge") or {}).items()}
    edge_types = list(dict.fromkeys(list(senders) + list(edges) + list(edge_counts)))
    n_edge = {}
    for et in edge_types:
        rows = edges.get(et)
        if rows is None and et in senders:
            rows = senders[et].reshape(-1, 1)
        n_edge[et] = _count(f"n_edge[{et}]", edge_counts.get(et), rows)
        senders.setdefault(et, torch.zeros(0, dtype=torch.int64))
        receivers.setdefault(et, torch.zeros(0, dtype=torch.int64))
    return HeteroGraphsTuple(nodes=nodes, n_node=n_node, edges=edges, senders=senders, receivers=receivers,
                             n_edge=n_edge, globals=_globals_row(d.get("globals")))


def to_data_dicts(graph: AnyGraph) -> list[dict[str, Any]]:
    """One dict of tensors per graph (the inverse of :func:`from_data_dicts`); globals as ``[Fg]``."""
    out = []
    for g in unbatch(graph):
        globals_ = None if g.globals is None else g.globals[0]
        if isinstance(g, GraphsTuple):
            out.append({"nodes": g.nodes, "edges": g.edges, "senders": g.senders, "receivers": g.receivers,
                        "globals": globals_, "n_node": int(g.n_node[0]), "n_edge": int(g.n_edge[0])})
        else:
            out.append({
                "nodes": dict(g.nodes), "edges": dict(g.edges), "senders": dict(g.senders),
                "receivers": dict(g.receivers), "globals": globals_,
                "n_node": {t: int(c[0]) for t, c in g.n_node.items()},
                "n_edge": {et: int(c[0]) for et, c in g.n_edge.items()},
            })
    return out
