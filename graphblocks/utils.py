"""Batching, slicing, padding and conversion of graph containers.

Each function takes a :class:`~graphblocks.GraphsTuple` or a :class:`~graphblocks.HeteroGraphsTuple`.

- ``batch([g_1, ..., g_k])``: one container with all graphs, features concatenated and edge
  indices offset (graph_nets layout). ``unbatch(g)`` is its inverse: a list of one-graph containers.
- ``get_graph(g, i)`` / ``get_graph(g, slice(a, b))`` / ``get_graph(g, ids)``: the graphs ``i``, ``a..b-1``
  or ``ids`` (any order, repeats allowed) as a container.
- ``feature_fields(g)`` / ``replace_features(g, fields)``: the feature tensors by a stable name, and back.
- ``pad(g, num_nodes, num_edges, num_graphs)`` adds padding nodes, edges and graphs so every
  batch has the same static shapes (torch.compile, CUDA graphs); it returns a :class:`Padded`
  holding the padded graph and boolean masks of the real rows. ``unpad(padded)`` removes them.
- ``from_data_dicts`` / ``to_data_dicts``: lists of plain dicts of arrays, one dict per graph.
- ``fully_connect(g)``: every ordered pair of nodes of each graph as its edges.
- ``set_zero_node_features`` / ``set_zero_edge_features`` / ``set_zero_global_features``: zero
  features of a given width where a field is ``None`` (graph_nets names).
"""

from __future__ import annotations

import sys
from collections import abc
from typing import Any, Callable, Mapping, NamedTuple, Optional, Sequence, TypeVar, Union, cast

import torch
from torch import Tensor

from .graphs import AnyGraph, EdgeType, GraphsTuple, GraphValidationError, HeteroGraphsTuple, edge_type_key

__all__ = [
    "Padded",
    "batch",
    "from_data_dicts",
    "fully_connect",
    "get_graph",
    "feature_fields",
    "pad",
    "replace_features",
    "segment_rows",
    "set_zero_edge_features",
    "set_zero_global_features",
    "set_zero_node_features",
    "to_data_dicts",
    "unbatch",
    "unpad",
]

_K = TypeVar("_K")  # a node type or an edge type


# ----------------------------------------------------------------------------- batch


def _present(field: str, values: Sequence[Any]) -> bool:
    """Whether a field is in every graph (``True``) or in none (``False``); a mix is an error."""
    missing = [i for i, v in enumerate(values) if v is None]
    if len(missing) == len(values):
        return False
    if missing:
        raise GraphValidationError(f"{field}: expected every graph to have it or none, graphs {missing} have None")
    return True


def _check_one_width(field: str, values: Sequence[Any]) -> int:
    widths: set[int] = {v.shape[-1] for v in values}
    if len(widths) != 1:
        raise GraphValidationError(f"{field}: expected the same feature width in every graph, got {sorted(widths)}")
    return widths.pop()


def _cat_optional(field: str, values: Sequence[Optional[Tensor]]) -> Optional[Tensor]:
    if not _present(field, values):
        return None
    _check_one_width(field, values)
    return torch.cat(list(values), dim=0)  # type: ignore[arg-type]


def _offset_cat(flat: Tensor, rows: Sequence[int], counts: Sequence[int]) -> Tensor:
    """Shift concatenated local edge indices past the rows of the parts before their own.

    ``flat`` joins the indices of several parts, ``counts[k]`` of them indexing the ``rows[k]`` rows of
    part ``k``; the result indexes the concatenated rows. One ``repeat_interleave``, no op per part.
    """
    sizes = torch.tensor(list(rows), dtype=torch.int64, device=flat.device)
    starts = torch.cumsum(sizes, 0) - sizes
    repeats = torch.tensor(list(counts), dtype=torch.int64, device=flat.device)
    return flat + torch.repeat_interleave(starts, repeats, output_size=flat.shape[0])


def _batch_homogeneous(graphs: Sequence[GraphsTuple]) -> GraphsTuple:
    node_rows, edge_rows = [g.num_nodes for g in graphs], [g.num_edges for g in graphs]
    return GraphsTuple(
        nodes=_cat_optional("nodes", [g.nodes for g in graphs]),
        edges=_cat_optional("edges", [g.edges for g in graphs]),
        globals=_cat_optional("globals", [g.globals for g in graphs]),
        senders=_offset_cat(torch.cat([g.senders for g in graphs]), node_rows, edge_rows),
        receivers=_offset_cat(torch.cat([g.receivers for g in graphs]), node_rows, edge_rows),
        n_node=torch.cat([g.n_node for g in graphs]),
        n_edge=torch.cat([g.n_edge for g in graphs]),
    )


def _same_types(graphs: Sequence[HeteroGraphsTuple]) -> None:
    first = graphs[0]
    for i, g in enumerate(graphs[1:], 1):
        if set(g.node_types) != set(first.node_types):
            raise GraphValidationError(
                f"n_node: graph {i} has node types {sorted(g.node_types)}, graph 0 {sorted(first.node_types)}"
            )
        if set(g.edge_types) != set(first.edge_types):
            raise GraphValidationError(
                f"n_edge: graph {i} has edge types {sorted(map(str, g.edge_types))}, "
                f"graph 0 {sorted(map(str, first.edge_types))}"
            )


def _batch_hetero(graphs: Sequence[HeteroGraphsTuple]) -> HeteroGraphsTuple:
    _same_types(graphs)
    first = graphs[0]
    node_rows = {t: [g.num_nodes[t] for g in graphs] for t in first.node_types}
    senders, receivers = {}, {}
    for et in first.edge_types:
        edge_rows = [g.num_edges[et] for g in graphs]
        senders[et] = _offset_cat(torch.cat([g.senders[et] for g in graphs]), node_rows[et.src], edge_rows)
        receivers[et] = _offset_cat(torch.cat([g.receivers[et] for g in graphs]), node_rows[et.dst], edge_rows)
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


def _graph_range(index: object, num_graphs: int) -> tuple[int, int]:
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


def segment_rows(starts: Tensor, counts: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Rows of the segments ``[starts[i], starts[i] + counts[i])``, concatenated in order.

    ``starts, counts [m]`` int64. Returns ``(rows [R], segment [R], new_starts [m])``: the source rows
    (``R = counts.sum()``), the position ``i`` of the segment each row came from, and where each
    segment starts in the output. The rows of graphs ``ids`` of a batch are
    ``segment_rows(starts[ids], counts[ids])`` with ``starts = cumsum(counts) - counts``.
    """
    new_starts = torch.cumsum(counts, 0) - counts
    total = int(counts.sum())
    device = counts.device
    segment = torch.repeat_interleave(torch.arange(counts.shape[0], device=device), counts, output_size=total)
    rows = starts.index_select(0, segment) + torch.arange(total, device=device) - new_starts.index_select(0, segment)
    return rows, segment, new_starts


def _graph_ids(index: Any, num_graphs: int, device: torch.device) -> Tensor:
    """``index`` (a 1-d integer tensor or a sequence of ints) as checked int64 graph ids on ``device``."""
    if isinstance(index, Tensor):
        if index.dim() != 1 or index.dtype in (torch.bool, torch.uint8) or index.is_floating_point():
            raise GraphValidationError(
                f"index: expected a 1-d integer tensor of graph ids, got {index.dtype} of shape {tuple(index.shape)}"
            )
        ids = index.to(device=device, dtype=torch.int64)
    else:
        if not all(isinstance(i, int) and not isinstance(i, bool) for i in index):
            raise GraphValidationError("index: expected a sequence of int graph ids")
        ids = torch.as_tensor(list(index), dtype=torch.int64, device=device)
    if ids.numel() and not (int(ids.min()) >= 0 and int(ids.max()) < num_graphs):
        raise GraphValidationError(f"index: expected graph ids in [0, {num_graphs}), got {ids.tolist()}")
    return ids


def _select_rows(graph: AnyGraph, key: Any, counts: Tensor, ids: Tensor) -> tuple[Tensor, ...]:
    """For the graphs ``ids``: ``(counts [m], rows [R], segment [R], new_starts [m], old_starts [m])``.

    The first row of every graph (``key``: the field or type of ``counts``) is kept in the structure cache.
    """
    starts = graph.cached(("graph_starts", key), lambda: torch.cumsum(counts, 0) - counts).index_select(0, ids)
    picked = counts.index_select(0, ids)
    rows, segment, new_starts = segment_rows(starts, picked)
    return picked, rows, segment, new_starts, starts


def _take_rows(t: Optional[Tensor], rows: Tensor) -> Optional[Tensor]:
    return None if t is None else t.index_select(0, rows)


def _select_graphs(graph: AnyGraph, ids: Tensor) -> AnyGraph:
    """The graphs ``ids [m]`` (any order, repeats allowed) of a batch, batched in that order."""
    globals_ = _take_rows(graph.globals, ids)
    if isinstance(graph, GraphsTuple):
        n_node, node_rows, _, node_new, node_old = _select_rows(graph, "nodes", graph.n_node, ids)
        n_edge, edge_rows, edge_graph, _, _ = _select_rows(graph, "edges", graph.n_edge, ids)
        shift = (node_new - node_old).index_select(0, edge_graph)  # old node row -> new node row, per edge
        return GraphsTuple(
            nodes=_take_rows(graph.nodes, node_rows),
            edges=_take_rows(graph.edges, edge_rows),
            senders=graph.senders.index_select(0, edge_rows) + shift,
            receivers=graph.receivers.index_select(0, edge_rows) + shift,
            globals=globals_,
            n_node=n_node,
            n_edge=n_edge,
        )
    return _select_hetero_graphs(graph, ids, globals_)


def _select_hetero_graphs(graph: HeteroGraphsTuple, ids: Tensor, globals_: Optional[Tensor]) -> HeteroGraphsTuple:
    nodes: dict[str, Optional[Tensor]] = {}
    n_node: dict[str, Tensor] = {}
    node_shift: dict[str, Tensor] = {}
    for t in graph.node_types:
        n_node[t], rows, _, new, old = _select_rows(graph, t, graph.n_node[t], ids)
        nodes[t] = _take_rows(graph.nodes.get(t), rows)
        node_shift[t] = new - old
    edges: dict[EdgeType, Optional[Tensor]] = {}
    senders: dict[EdgeType, Tensor] = {}
    receivers: dict[EdgeType, Tensor] = {}
    n_edge: dict[EdgeType, Tensor] = {}
    for et in graph.edge_types:
        n_edge[et], rows, edge_graph, _, _ = _select_rows(graph, et, graph.n_edge[et], ids)
        edges[et] = _take_rows(graph.edges.get(et), rows)
        senders[et] = graph.senders[et].index_select(0, rows) + node_shift[et.src].index_select(0, edge_graph)
        receivers[et] = graph.receivers[et].index_select(0, rows) + node_shift[et.dst].index_select(0, edge_graph)
    return HeteroGraphsTuple(
        nodes=nodes, n_node=n_node, edges=edges, senders=senders, receivers=receivers, n_edge=n_edge, globals=globals_
    )


def _is_id_list(index: object) -> bool:
    """A tensor or sequence of graph ids (a str is a sequence too, but of characters)."""
    return isinstance(index, (Tensor, abc.Sequence)) and not isinstance(index, str)


def get_graph(graph: AnyGraph, index: Union[int, slice, Tensor, Sequence[int]]) -> AnyGraph:
    """Graphs of a batch, as a container with local edge indices.

    ``index``: an int (graph ``i``, negative counts from the end), a slice with step 1 (graphs
    ``a..b-1``), or graph ids ``[m]`` (a 1-d integer tensor or a sequence of ints in ``[0, G)``; any
    order, repeats allowed): the batch of those graphs in that order, the same as
    ``batch([get_graph(graph, i) for i in ids])`` in a few ``index_select`` calls (rollout minibatches,
    one world of a batched observation). Bad indices raise :class:`GraphValidationError`.
    """
    if not isinstance(index, (int, slice)):
        if isinstance(index, Tensor) and index.dim() == 0:
            raise GraphValidationError("index: expected an int, a slice or 1-d graph ids, got a 0-d tensor")
        if _is_id_list(index):
            return _select_graphs(graph, _graph_ids(index, graph.num_graphs, graph.device))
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
            f"num_graphs: expected more than the {graph.num_graphs} real graphs (room for a padding graph), "
            f"got {num_graphs}"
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
        return Padded(
            padded, graph_mask, _mask(graph.num_nodes, num_nodes, device), _mask(graph.num_edges, num_edges, device), G
        )

    if not isinstance(num_nodes, Mapping) or not isinstance(num_edges, Mapping):
        raise GraphValidationError(
            "num_nodes/num_edges: expected mappings per node type / edge type for a HeteroGraphsTuple"
        )
    edge_budget = {EdgeType.coerce(k): v for k, v in num_edges.items()}
    for name, budget, types in (
        ("num_nodes", num_nodes, graph.node_types),
        ("num_edges", edge_budget, graph.edge_types),
    ):
        if set(budget) != set(types):
            raise GraphValidationError(
                f"{name}: expected a target for exactly the types {sorted(map(str, types))}, "
                f"got {sorted(map(str, budget))}"
            )
    extra_nodes_of = {t: _check_budget(f"num_nodes[{t!r}]", graph.num_nodes[t], num_nodes[t]) for t in graph.node_types}
    nodes, n_node, node_mask = {}, {}, {}
    for t in graph.node_types:
        nodes[t] = _pad_rows(graph.nodes.get(t), extra_nodes_of[t])
        n_node[t] = torch.cat([graph.n_node[t], _padding_counts(G, extra_nodes_of[t], num_graphs, device)])
        node_mask[t] = _mask(graph.num_nodes[t], num_nodes[t], device)
    edges, senders, receivers, n_edge, edge_mask = {}, {}, {}, {}, {}
    for et in graph.edge_types:
        extra = _check_budget(f"num_edges[{et}]", graph.num_edges[et], edge_budget[et])
        if extra and not (extra_nodes_of[et.src] and extra_nodes_of[et.dst]):
            raise GraphValidationError(
                f"num_nodes: padding edges of {et} need a padding node of types {et.src!r} and {et.dst!r}"
            )
        edges[et] = _pad_rows(graph.edges.get(et), extra)
        senders[et] = torch.cat(
            [graph.senders[et], torch.full((extra,), graph.num_nodes[et.src], dtype=torch.int64, device=device)]
        )
        receivers[et] = torch.cat(
            [graph.receivers[et], torch.full((extra,), graph.num_nodes[et.dst], dtype=torch.int64, device=device)]
        )
        n_edge[et] = torch.cat([graph.n_edge[et], _padding_counts(G, extra, num_graphs, device)])
        edge_mask[et] = _mask(graph.num_edges[et], edge_budget[et], device)
    padded_h = HeteroGraphsTuple(
        nodes=nodes,
        n_node=n_node,
        edges=edges,
        senders=senders,
        receivers=receivers,
        n_edge=n_edge,
        globals=_pad_rows(graph.globals, extra_graphs),
    )
    return Padded(padded_h, graph_mask, node_mask, edge_mask, G)


def unpad(padded: Padded) -> AnyGraph:
    """The real graphs of a :class:`Padded` batch (padding graphs come last)."""
    return get_graph(padded.graph, slice(0, padded.num_graphs))


# ----------------------------------------------------------------------------- data dicts

_DICT_KEYS = frozenset({"nodes", "edges", "senders", "receivers", "globals", "n_node", "n_edge"})
_NO_EDGES = torch.zeros(0, dtype=torch.int64)  # senders/receivers of a dict without them; left out of the join

# ``from_data_dicts`` reads every dict once and keeps each value as it came (a numpy array or a
# tensor; anything else goes through ``torch.as_tensor``), checks the shapes of each graph on
# their own, then joins each field with one concatenation. Numpy arrays of one dtype are joined
# by numpy and converted once: a per-array ``torch.from_numpy`` costs more than the join.
# graphblocks does not depend on numpy: numpy's array type joins ``_ARRAY_TYPES`` once numpy is
# loaded (no numpy array can exist before); ``from_data_dicts`` refreshes it on every call.
_ARRAY_TYPES: tuple[type, ...] = (Tensor,)


def _refresh_array_types() -> None:
    global _ARRAY_TYPES
    if len(_ARRAY_TYPES) == 1 and "numpy" in sys.modules:
        _ARRAY_TYPES = (Tensor, sys.modules["numpy"].ndarray)


def _is_ndarray(value: Any) -> bool:
    return len(_ARRAY_TYPES) > 1 and isinstance(value, _ARRAY_TYPES[1])


def _is_mapping(value: Any) -> bool:
    # Arrays first: an isinstance check against the abstract Mapping is several times slower.
    return not isinstance(value, _ARRAY_TYPES) and not isinstance(value, list) and isinstance(value, abc.Mapping)


def _as_tensor(field: str, value: Any) -> Tensor:
    if isinstance(value, Tensor):
        return value
    if _is_ndarray(value):
        try:
            return torch.from_numpy(value)
        except (TypeError, ValueError):
            pass  # negative strides, object or non-native dtypes: as_tensor decides below
    try:
        return torch.as_tensor(value)
    except Exception as e:  # noqa: BLE001 - re-raised with the field name
        raise GraphValidationError(f"{field}: expected an array-like, got {type(value).__name__} ({e})") from None


def _array(field: str, value: Any) -> Any:
    """One graph's value as a numpy array or a tensor (``None`` stays ``None``)."""
    if value is None or isinstance(value, _ARRAY_TYPES):
        return value
    return _as_tensor(field, value)


def _index_array(field: str, value: Any) -> Any:
    """One graph's senders or receivers, flattened to ``[e]``; ``None`` means no edges."""
    if value is None:
        return _NO_EDGES
    t = _array(field, value)
    return t if t.ndim == 1 else t.reshape(-1)


def _join(field: str, arrays: Sequence[Any]) -> Tensor:
    """``torch.cat`` of the arrays of all graphs, with one conversion where they are numpy arrays of one dtype."""
    ndarray = _ARRAY_TYPES[1] if len(_ARRAY_TYPES) > 1 else None
    if ndarray is not None and all(isinstance(a, ndarray) for a in arrays) and len({a.dtype for a in arrays}) == 1:
        try:
            return torch.from_numpy(sys.modules["numpy"].concatenate(arrays))
        except (TypeError, ValueError):
            pass  # dtypes torch has not: the per-array path raises the error
    return torch.cat([_as_tensor(field, a) for a in arrays])


def _first_device(values: Sequence[Optional[Tensor]]) -> torch.device:
    return next((v.device for v in values if v is not None), torch.device("cpu"))


def _float_features(t: Tensor) -> Tensor:
    return t if t.is_floating_point() else t.to(torch.get_default_dtype())


def _join_features(field: str, arrays: Sequence[Any]) -> Optional[Tensor]:
    """``[rows, F]`` features of all graphs (each checked 2-d); integer and bool become the default float dtype."""
    if not _present(field, arrays):
        return None
    _check_one_width(field, arrays)
    return _float_features(_join(field, arrays))


def _join_globals(arrays: Sequence[Any]) -> Optional[Tensor]:
    """``[G, Fg]`` from one globals vector per graph (any shape, flattened)."""
    if not _present("globals", arrays):
        return None
    flat = [a if a.ndim == 1 else a.reshape(-1) for a in arrays]
    width = _check_one_width("globals", flat)
    return _float_features(_join("globals", flat)).reshape(len(flat), width)


def _join_index(field: str, arrays: Sequence[Any]) -> Tensor:
    given = [a for a in arrays if a is not _NO_EDGES]  # so numpy arrays of the others join by numpy
    t = _join(field, given) if given else _NO_EDGES
    return t if t.dtype == torch.int64 else t.to(torch.int64)


def _count(field: str, explicit: Any, rows: Any, i: int) -> int:
    """The number of rows of one graph: ``explicit`` if given, else the rows of ``rows``."""
    if explicit is None:
        if rows is None:
            raise GraphValidationError(f"{field}: give it (an int) when the features are None; dicts[{i}] has neither")
        n: int = rows.shape[0]
        return n
    if isinstance(explicit, int) and not isinstance(explicit, bool):
        count = explicit
    else:
        t = torch.as_tensor(explicit)
        if t.numel() != 1 or t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
            raise GraphValidationError(f"{field}: expected one int per graph, got {explicit!r} in dicts[{i}]")
        count = int(t.reshape(()))
    if count < 0:
        raise GraphValidationError(f"{field}: expected non-negative counts, got {count} in dicts[{i}]")
    return count


def _check_rows(field: str, features: Any, rows: int, i: int) -> None:
    """Features of one graph are ``None`` or ``[rows, F]``; the message names the dict."""
    if features is None:
        return
    if features.ndim != 2:
        raise GraphValidationError(
            f"{field}: expected a 2-d array [rows, features], got shape {tuple(features.shape)} in dicts[{i}]"
        )
    if features.shape[0] != rows:
        raise GraphValidationError(
            f"{field}: expected {rows} rows in dicts[{i}], got {features.shape[0]} rows (shape {tuple(features.shape)})"
        )


def _rows(field: str, count_field: str, features: Any, explicit: Any, i: int, index: Any = None) -> int:
    """The rows of one graph: ``explicit``, else the rows of ``features``, else the length of ``index``.

    Checks that ``features`` (``None`` or ``[rows, F]``) has that many rows.
    """
    if explicit is None:  # the common case first: the count is the rows of what was given
        if features is not None and features.ndim == 2:
            n: int = features.shape[0]
            return n
        if features is None and index is not None:
            return cast(int, index.shape[0])
    rows = _count(count_field, explicit, features if features is not None else index, i)
    _check_rows(field, features, rows, i)
    return rows


def _check_lengths(suffix: str, senders: Any, receivers: Any, rows: int, i: int) -> None:
    for name, idx in (("senders", senders), ("receivers", receivers)):
        if idx.shape[0] != rows:
            raise GraphValidationError(
                f"{name}{suffix}: expected length {rows} (n_edge) in dicts[{i}], got {idx.shape[0]}"
            )


def from_data_dicts(dicts: Sequence[Mapping[str, Any]]) -> AnyGraph:
    """Build a batch from one dict per graph.

    Homogeneous keys: ``nodes [n, Fn]``, ``edges [e, Fe]``, ``senders [e]``, ``receivers [e]``,
    ``globals [Fg]`` (any of them may be missing or ``None``), and optional ``n_node``/``n_edge``
    (needed when the features are ``None``). A dict whose ``nodes``, ``edges``, ``senders`` or
    ``receivers`` is a mapping (keyed by node type / edge type) builds a :class:`HeteroGraphsTuple`
    the same way, with ``n_node``/``n_edge`` mappings where features are absent.
    Arrays may be numpy arrays, lists or tensors; integer features become the default float dtype.
    The result equals :func:`batch` of the one-graph containers; it is built without them, each
    field concatenated once over all dicts.
    """
    dicts = list(dicts)
    if not dicts:
        raise GraphValidationError("dicts: expected at least one graph dict")
    _refresh_array_types()
    hetero = []
    for i, d in enumerate(dicts):
        if not _DICT_KEYS.issuperset(d):
            raise GraphValidationError(f"dicts[{i}]: unknown key(s) {sorted(set(d) - _DICT_KEYS)}")
        hetero.append(any(_is_mapping(v) for v in d.values()))
    if all(hetero):
        return _hetero_from_dicts(dicts)
    if not any(hetero):
        return _homogeneous_from_dicts(dicts)
    raise GraphValidationError(
        f"dicts: expected all homogeneous or all heterogeneous (typed by mappings) graph dicts; "
        f"dicts[{hetero.index(True)}] is heterogeneous, dicts[{hetero.index(False)}] homogeneous"
    )


def _homogeneous_from_dicts(dicts: Sequence[Mapping[str, Any]]) -> GraphsTuple:
    nodes, edges, senders, receivers, globals_, n_node, n_edge = [], [], [], [], [], [], []
    for i, d in enumerate(dicts):
        x, e = _array("nodes", d.get("nodes")), _array("edges", d.get("edges"))
        s, r = _index_array("senders", d.get("senders")), _index_array("receivers", d.get("receivers"))
        n = _rows("nodes", "n_node", x, d.get("n_node"), i)
        m = _rows("edges", "n_edge", e, d.get("n_edge"), i, index=s)
        _check_lengths("", s, r, m, i)
        nodes.append(x)
        edges.append(e)
        senders.append(s)
        receivers.append(r)
        globals_.append(_array("globals", d.get("globals")))
        n_node.append(n)
        n_edge.append(m)
    nodes_, edges_, globals_t = _join_features("nodes", nodes), _join_features("edges", edges), _join_globals(globals_)
    senders_ = _offset_cat(_join_index("senders", senders), n_node, n_edge)
    device = _first_device([nodes_, edges_, globals_t, senders_])  # counts go where the data is
    return GraphsTuple(
        nodes=nodes_,
        edges=edges_,
        globals=globals_t,
        senders=senders_.to(device),
        receivers=_offset_cat(_join_index("receivers", receivers), n_node, n_edge).to(device),
        n_node=torch.tensor(n_node, dtype=torch.int64, device=device),
        n_edge=torch.tensor(n_edge, dtype=torch.int64, device=device),
    )


def _hetero_keys(d: Mapping[str, Any], i: int, edge_type: Callable[[Any], EdgeType]) -> dict[str, Any]:
    """One hetero graph dict with its edge type keys normalized; values stay as given."""
    parts = {name: d.get(name) or {} for name in ("nodes", "n_node")}
    for name in ("edges", "senders", "receivers", "n_edge"):
        parts[name] = {edge_type(k): v for k, v in (d.get(name) or {}).items()}
    parts["node_types"] = list(dict.fromkeys([*parts["nodes"], *parts["n_node"]]))
    parts["edge_types"] = list(dict.fromkeys([*parts["senders"], *parts["edges"], *parts["n_edge"]]))
    extra = set(parts["receivers"]) - set(parts["edge_types"])
    if extra:
        raise GraphValidationError(
            f"receivers: expected edge types among {sorted(map(str, parts['edge_types']))} (the keys of senders, "
            f"edges and n_edge), got {sorted(map(str, extra))} in dicts[{i}]"
        )
    return parts


def _hetero_from_dicts(dicts: Sequence[Mapping[str, Any]]) -> HeteroGraphsTuple:
    coerced: dict[Any, EdgeType] = {}

    def edge_type(key: Any) -> EdgeType:  # the same few keys come in every dict: normalize each once
        if key not in coerced:
            coerced[key] = EdgeType.coerce(key)
        return coerced[key]

    graphs = [_hetero_keys(d, i, edge_type) for i, d in enumerate(dicts)]
    node_types, edge_types = graphs[0]["node_types"], graphs[0]["edge_types"]
    for i, g in enumerate(graphs[1:], 1):
        if set(g["node_types"]) != set(node_types):
            raise GraphValidationError(
                f"n_node: graph {i} has node types {sorted(g['node_types'])}, graph 0 {sorted(node_types)}"
            )
        if set(g["edge_types"]) != set(edge_types):
            raise GraphValidationError(
                f"n_edge: graph {i} has edge types {sorted(map(str, g['edge_types']))}, "
                f"graph 0 {sorted(map(str, edge_types))}"
            )
    for et in edge_types:  # checked here, not by the container: the offsets below index n_node by both ends
        for side in (et.src, et.dst):
            if side not in node_types:
                raise GraphValidationError(
                    f"n_edge[{et}]: expected node types among {sorted(node_types)}, got {side!r}"
                )
    nodes, n_node = {}, {}
    for t in node_types:
        field, count_field = f"nodes[{t!r}]", f"n_node[{t!r}]"
        xs, counts = [], []
        for i, g in enumerate(graphs):
            x = _array(field, g["nodes"].get(t))
            n = _rows(field, count_field, x, g["n_node"].get(t), i)
            xs.append(x)
            counts.append(n)
        nodes[t], n_node[t] = _join_features(field, xs), counts
    edges, senders, receivers, n_edge = {}, {}, {}, {}
    for et in edge_types:
        field, count_field, suffix = f"edges[{et}]", f"n_edge[{et}]", f"[{et}]"
        es, ss, rs, counts = [], [], [], []
        for i, g in enumerate(graphs):
            e = _array(field, g["edges"].get(et))
            s = _index_array(f"senders{suffix}", g["senders"].get(et))
            r = _index_array(f"receivers{suffix}", g["receivers"].get(et))
            m = _rows(field, count_field, e, g["n_edge"].get(et), i, index=s if et in g["senders"] else None)
            _check_lengths(suffix, s, r, m, i)
            es.append(e)
            ss.append(s)
            rs.append(r)
            counts.append(m)
        edges[et], n_edge[et] = _join_features(field, es), counts
        senders[et] = _offset_cat(_join_index(f"senders{suffix}", ss), n_node[et.src], counts)
        receivers[et] = _offset_cat(_join_index(f"receivers{suffix}", rs), n_node[et.dst], counts)
    globals_ = _join_globals([_array("globals", d.get("globals")) for d in dicts])
    device = _first_device([*nodes.values(), *edges.values(), globals_, *senders.values()])  # counts go there
    return HeteroGraphsTuple(
        nodes=nodes,
        n_node={t: torch.tensor(c, dtype=torch.int64, device=device) for t, c in n_node.items()},
        edges=edges,
        senders={et: s.to(device) for et, s in senders.items()},
        receivers={et: r.to(device) for et, r in receivers.items()},
        n_edge={et: torch.tensor(c, dtype=torch.int64, device=device) for et, c in n_edge.items()},
        globals=globals_,
    )


def to_data_dicts(graph: AnyGraph) -> list[dict[str, Any]]:
    """One dict of tensors per graph (the inverse of :func:`from_data_dicts`); globals as ``[Fg]``."""
    out: list[dict[str, Any]] = []
    for g in unbatch(graph):
        globals_ = None if g.globals is None else g.globals[0]
        if isinstance(g, GraphsTuple):
            out.append(
                {
                    "nodes": g.nodes,
                    "edges": g.edges,
                    "senders": g.senders,
                    "receivers": g.receivers,
                    "globals": globals_,
                    "n_node": int(g.n_node[0]),
                    "n_edge": int(g.n_edge[0]),
                }
            )
        else:
            out.append(
                {
                    "nodes": dict(g.nodes),
                    "edges": dict(g.edges),
                    "senders": dict(g.senders),
                    "receivers": dict(g.receivers),
                    "globals": globals_,
                    "n_node": {t: int(c[0]) for t, c in g.n_node.items()},
                    "n_edge": {et: int(c[0]) for et, c in g.n_edge.items()},
                }
            )
    return out


# ----------------------------------------------------------------------------- structure and feature utilities


def _all_pairs(n_src: Tensor, n_dst: Tensor, skip_self: bool) -> tuple[Tensor, Tensor, Tensor]:
    """Every (sender, receiver) pair of nodes within each graph, ordered by graph, sender, then receiver.

    ``n_src``, ``n_dst``: ``[G]`` nodes of the sender and receiver type. Returns ``senders [E]``,
    ``receivers [E]`` (global rows) and ``n_edge [G]``; ``skip_self`` leaves out ``sender == receiver``
    (for one node type without self loops).
    """
    receivers_per_sender = (n_dst - 1).clamp(min=0) if skip_self else n_dst
    n_edge = n_src * receivers_per_sender
    num_edges = int(n_edge.sum()) if n_edge.numel() else 0
    device = n_src.device
    edge_graph = torch.repeat_interleave(torch.arange(n_edge.shape[0], device=device), n_edge, output_size=num_edges)
    position = torch.arange(num_edges, device=device) - (torch.cumsum(n_edge, 0) - n_edge)[edge_graph]
    width = receivers_per_sender[edge_graph]  # > 0 on every edge row
    sender, receiver = position // width, position % width
    if skip_self:
        receiver = receiver + (receiver >= sender)  # skip the diagonal
    src_start, dst_start = torch.cumsum(n_src, 0) - n_src, torch.cumsum(n_dst, 0) - n_dst
    return sender + src_start[edge_graph], receiver + dst_start[edge_graph], n_edge


def fully_connect(graph: AnyGraph, self_loops: bool = False) -> AnyGraph:
    """Replace the edges of every graph by all ordered pairs of its nodes; edge features become ``None``.

    Edges are ordered graph after graph, then by sender, then by receiver (graph_nets'
    ``fully_connect_graph_static`` order); ``self_loops`` adds ``i -> i``. A graph of ``n`` nodes gets
    ``n * n`` edges with self loops and ``n * (n - 1)`` without. For a :class:`HeteroGraphsTuple` every
    edge type ``(src, dst)`` gets all pairs of a ``src`` node and a ``dst`` node of the same graph
    (``self_loops`` applies where ``src == dst``). Nodes, globals and counts of nodes stay.
    """
    if isinstance(graph, GraphsTuple):
        senders, receivers, n_edge = _all_pairs(graph.n_node, graph.n_node, skip_self=not self_loops)
        return graph.replace(edges=None, senders=senders, receivers=receivers, n_edge=n_edge)
    if not isinstance(graph, HeteroGraphsTuple):
        raise TypeError(f"graph: expected a GraphsTuple or a HeteroGraphsTuple, got {type(graph).__name__}")
    return _fully_connect_hetero(graph, self_loops)


def _fully_connect_hetero(graph: HeteroGraphsTuple, self_loops: bool) -> HeteroGraphsTuple:
    senders: dict[EdgeType, Tensor] = {}
    receivers: dict[EdgeType, Tensor] = {}
    n_edge: dict[EdgeType, Tensor] = {}
    for et in graph.edge_types:
        skip_self = et.src == et.dst and not self_loops
        senders[et], receivers[et], n_edge[et] = _all_pairs(graph.n_node[et.src], graph.n_node[et.dst], skip_self)
    return graph.replace(
        edges={et: None for et in graph.edge_types}, senders=senders, receivers=receivers, n_edge=n_edge
    )


def _edge_type_name(et: EdgeType) -> str:
    return f"edges/{edge_type_key(et)}"


def feature_fields(graph: AnyGraph) -> dict[str, Optional[Tensor]]:
    """The feature tensors of a graph (``None`` where absent) by a stable name, in a fixed order.

    ``GraphsTuple``: ``"nodes"``, ``"edges"``, ``"globals"``. ``HeteroGraphsTuple``: ``"nodes/<type>"``
    for each node type, ``"edges/<src>-><rel>-><dst>"`` (:func:`edge_type_key`) for each edge type (the
    graph's type order), then ``"globals"``. The names are plain strings, so they can key saved state (per-field running
    statistics, checkpoints); :func:`replace_features` takes them back.
    """
    if isinstance(graph, GraphsTuple):
        return {"nodes": graph.nodes, "edges": graph.edges, "globals": graph.globals}
    _check_graph(graph)
    fields: dict[str, Optional[Tensor]] = {f"nodes/{t}": graph.nodes.get(t) for t in graph.node_types}
    fields.update({_edge_type_name(et): graph.edges.get(et) for et in graph.edge_types})
    fields["globals"] = graph.globals
    return fields


def replace_features(graph: AnyGraph, fields: Mapping[str, Optional[Tensor]]) -> AnyGraph:
    """A copy of ``graph`` with the named feature tensors replaced (names of :func:`feature_fields`).

    Fields not named keep their tensors; the structure (and its cache) is kept. An unknown name raises
    :class:`GraphValidationError` listing the valid ones.
    """
    valid = feature_fields(graph)
    unknown = [name for name in fields if name not in valid]
    if unknown:
        raise GraphValidationError(f"replace_features: unknown field(s) {unknown}; fields are {list(valid)}")
    if isinstance(graph, GraphsTuple):
        return graph.replace(**fields)
    out: dict[str, Any] = {}
    if any(name.startswith("nodes/") for name in fields):
        out["nodes"] = {t: fields.get(f"nodes/{t}", graph.nodes.get(t)) for t in graph.node_types}
    if any(name.startswith("edges/") for name in fields):
        out["edges"] = {et: fields.get(_edge_type_name(et), graph.edges.get(et)) for et in graph.edge_types}
    if "globals" in fields:
        out["globals"] = fields["globals"]
    return graph.replace(**out)


def _feature_tensors(graph: AnyGraph) -> list[Tensor]:
    return [v for v in feature_fields(graph).values() if v is not None]


def _zeros_dtype(graph: AnyGraph, dtype: Optional[torch.dtype]) -> torch.dtype:
    """``dtype``, else the dtype of the graph's features (so float64 graphs get float64 zeros), else the default."""
    if dtype is None:
        present = _feature_tensors(graph)
        return present[0].dtype if present else torch.get_default_dtype()
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise GraphValidationError(f"dtype: expected a floating torch dtype or None, got {dtype!r}")
    return dtype


def _check_size(name: str, size: Any) -> int:
    if not isinstance(size, int) or isinstance(size, bool) or size < 0:
        raise GraphValidationError(f"{name}: expected a non-negative int feature width, got {size!r}")
    return size


def _check_graph(graph: Any) -> None:
    if not isinstance(graph, (GraphsTuple, HeteroGraphsTuple)):
        raise TypeError(f"graph: expected a GraphsTuple or a HeteroGraphsTuple, got {type(graph).__name__}")


def _absent(field: str, value: Optional[Tensor], fn: str) -> None:
    if value is not None:
        raise GraphValidationError(
            f"{field}: {fn} sets features that are None, got a tensor of shape {list(value.shape)}; "
            f"replace them by None first to overwrite them"
        )


def _sizes_per_type(
    name: str, size: Union[int, Mapping[Any, int]], types: Sequence[_K], key: Callable[[Any], _K]
) -> dict[_K, int]:
    """``{type: width}`` from one width for every type or a mapping of some types to widths."""
    if not isinstance(size, Mapping):
        return {t: _check_size(name, size) for t in types}
    out: dict[_K, int] = {}
    for k, v in size.items():
        t = key(k)
        if t not in types:
            label = repr(t) if isinstance(t, str) else str(t)
            raise GraphValidationError(f"{name}: {label} is not a type of the graph (types: {sorted(map(str, types))})")
        out[t] = _check_size(f"{name}[{t!s}]", v)
    return out


def set_zero_node_features(
    graph: AnyGraph, size: Union[int, Mapping[str, int]], dtype: Optional[torch.dtype] = None
) -> AnyGraph:
    """Set the node features, which must be ``None``, to zeros ``[N, size]`` (graph_nets' name).

    For a :class:`HeteroGraphsTuple`, ``size`` is one width for every node type or a mapping
    ``{node_type: width}`` for some of them; each chosen type gets ``[N_t, width]`` zeros. ``dtype``
    defaults to the dtype of the graph's other features (else ``torch.get_default_dtype()``).
    """
    _check_graph(graph)
    dtype = _zeros_dtype(graph, dtype)
    if isinstance(graph, GraphsTuple):
        _absent("nodes", graph.nodes, "set_zero_node_features")
        rows = graph.num_nodes
        return graph.replace(nodes=torch.zeros(rows, _check_size("size", size), dtype=dtype, device=graph.device))
    nodes = dict(graph.nodes)
    for t, width in _sizes_per_type("size", size, graph.node_types, lambda k: k).items():
        _absent(f"nodes[{t!r}]", nodes.get(t), "set_zero_node_features")
        nodes[t] = torch.zeros(graph.num_nodes[t], width, dtype=dtype, device=graph.device)
    return graph.replace(nodes=nodes)


def set_zero_edge_features(
    graph: AnyGraph, size: Union[int, Mapping[Any, int]], dtype: Optional[torch.dtype] = None
) -> AnyGraph:
    """Set the edge features, which must be ``None``, to zeros ``[E, size]`` (graph_nets' name).

    For a :class:`HeteroGraphsTuple`, ``size`` is one width for every edge type or a mapping
    ``{edge_type: width}`` for some of them (keys: :class:`EdgeType` or tuples). ``dtype`` as in
    :func:`set_zero_node_features`.
    """
    _check_graph(graph)
    dtype = _zeros_dtype(graph, dtype)
    if isinstance(graph, GraphsTuple):
        _absent("edges", graph.edges, "set_zero_edge_features")
        rows = graph.num_edges
        return graph.replace(edges=torch.zeros(rows, _check_size("size", size), dtype=dtype, device=graph.device))
    edges = dict(graph.edges)
    for et, width in _sizes_per_type("size", size, graph.edge_types, EdgeType.coerce).items():
        _absent(f"edges[{et}]", edges.get(et), "set_zero_edge_features")
        edges[et] = torch.zeros(graph.num_edges[et], width, dtype=dtype, device=graph.device)
    return graph.replace(edges=edges)


def set_zero_global_features(graph: AnyGraph, size: int, dtype: Optional[torch.dtype] = None) -> AnyGraph:
    """Set the globals, which must be ``None``, to zeros ``[G, size]`` (graph_nets' name; hetero too).

    ``dtype`` as in :func:`set_zero_node_features`.
    """
    _check_graph(graph)
    dtype = _zeros_dtype(graph, dtype)
    _absent("globals", graph.globals, "set_zero_global_features")
    zeros = torch.zeros(graph.num_graphs, _check_size("size", size), dtype=dtype, device=graph.device)
    return graph.replace(globals=zeros)
