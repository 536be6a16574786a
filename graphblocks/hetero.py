"""Graph network blocks for :class:`~graphblocks.HeteroGraphsTuple` (typed nodes and edges).

Every edge type ``r = (src, dst, rel)`` has its own edge model, every node type its own node
model. Shapes: ``edges[r] [E_r, F_r]``, ``nodes[t] [N_t, F_t]``, ``globals [G, Fg]``.

- ``HeteroEdgeBlock``:   ``e'_k = phi_e^r([e_k, v^dst_{r_k}, v^src_{s_k}, u])`` for each edge type ``r``.
- ``HeteroNodeBlock``:   ``v'_i = phi_v^t([v_i, (x)_{r: dst=t} (+)_{k in r: r_k=i} e'_k, (x)_{r: src=t} (+) ..., u])``
- ``HeteroGlobalBlock``: ``u' = phi_u([(x)_t (+)_{i in t} v'_i, (x)_r (+)_{k in r} e'_k, u])``

``(+)`` (``reducer``) aggregates within one edge (or node) type; ``(x)`` (``type_combine``) combines
the per-type aggregates: ``"concat"`` (one input part per type, in sorted type order; the most
expressive) or elementwise ``sum | mean | max | min`` (needs equal widths; input width independent
of the number of types). A node type with no incoming edge type is still updated from its own
features and globals: it never vanishes. Types without a model pass through unchanged.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Mapping, Optional, Sequence, Union, cast

from torch import Tensor, nn

from .aggregation import REDUCERS, ReducerLike, check_reducer, combine, segment_counts
from .blocks import Model, part_index, reduce_segments, require_field
from .graphs import EdgeType, GraphsTuple, GraphValidationError, HeteroGraphsTuple, edge_type_key
from .mlp import Part, call_model

__all__ = [
    "HeteroEdgeBlock",
    "HeteroGlobalBlock",
    "HeteroGraphIndependent",
    "HeteroGraphNetwork",
    "HeteroNodeBlock",
    "TYPE_COMBINES",
    "add_reversed_edges",
    "from_homogeneous",
]

TYPE_COMBINES: tuple[str, ...] = ("concat",) + REDUCERS

EdgeTypeLike = Union[EdgeType, tuple]


class _Callable(nn.Module):
    """Holds a plain callable model so it can sit in a ``ModuleDict``."""

    def __init__(self, fn: Callable) -> None:
        super().__init__()
        self.fn = fn

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = self.fn(x)
        return out


def _as_module(model: Model) -> nn.Module:
    return model if isinstance(model, nn.Module) else _Callable(model)


def _edge_models(models: Mapping[EdgeTypeLike, Model]) -> tuple[nn.ModuleDict, dict[EdgeType, str]]:
    keys: dict[EdgeType, str] = {}
    dict_: dict[str, nn.Module] = {}
    for key, model in models.items():
        et = EdgeType.coerce(key)
        keys[et] = edge_type_key(et)
        dict_[keys[et]] = _as_module(model)
    return nn.ModuleDict(dict_), keys


def _node_models(models: Mapping[str, Model]) -> nn.ModuleDict:
    return nn.ModuleDict({t: _as_module(m) for t, m in models.items()})


def check_type_combine(type_combine: ReducerLike) -> ReducerLike:
    """``"concat"``, a reducer name or a reducer callable (see :func:`graphblocks.check_reducer`)."""
    if type_combine == "concat":
        return type_combine
    return check_reducer(type_combine, "type_combine")


def combine_types(aggregates: Sequence[Tensor], type_combine: ReducerLike, what: str) -> list[Tensor]:
    """Per-type aggregates ``[rows, F_r]`` -> model input parts (one per type, or one combined)."""
    if check_type_combine(type_combine) == "concat" or len(aggregates) <= 1:
        return list(aggregates)
    widths = {a.shape[-1] for a in aggregates}
    if len(widths) != 1:
        raise GraphValidationError(
            f"{what}: type_combine={type_combine!r} needs the same feature width for every type, got widths "
            f"{[a.shape[-1] for a in aggregates]}; use type_combine='concat' or encode to a common width"
        )
    return [combine(aggregates, type_combine)]


def _sorted_edge_types(graph: HeteroGraphsTuple) -> list[EdgeType]:
    return sorted(graph.edge_types)


def _edges_to_nodes(
    graph: HeteroGraphsTuple, et: EdgeType, side: str, reducer: ReducerLike, block: str, flag: str
) -> Tensor:
    """Aggregate ``edges[et]`` onto its ``dst`` (side='receivers') or ``src`` (side='senders') nodes."""
    edges = require_field(graph.edges.get(et), block, flag, f"edges[{et}]")
    node_type = et.dst if side == "receivers" else et.src
    index = getattr(graph, side)[et]
    rows = graph.num_nodes[node_type]
    return reduce_segments(
        graph,
        (side, et),
        edges,
        index,
        rows,
        reducer,
        lambda: graph.cached((side, et, edges.dtype, edges.device), lambda: segment_counts(index, rows, edges.dtype)),
    )


class HeteroEdgeBlock(nn.Module):
    """Edge update per edge type: ``edges[r] [E_r, F_r] -> [E_r, F_r']``.

    Model input order: ``[edges[r], nodes[r.dst][receivers], nodes[r.src][senders], globals]``.
    """

    def __init__(
        self,
        models: Mapping[EdgeTypeLike, Model],
        use_edges: bool = True,
        use_receiver_nodes: bool = True,
        use_sender_nodes: bool = True,
        use_globals: bool = False,
    ) -> None:
        super().__init__()
        if not (use_edges or use_receiver_nodes or use_sender_nodes or use_globals):
            raise ValueError("HeteroEdgeBlock: every use_* flag is False; the models would get no input")
        self.models, self._keys = _edge_models(models)
        self.use_edges = use_edges
        self.use_receiver_nodes = use_receiver_nodes
        self.use_sender_nodes = use_sender_nodes
        self.use_globals = use_globals

    def forward(self, graph: HeteroGraphsTuple) -> HeteroGraphsTuple:
        edges = dict(graph.edges)
        for et, key in self._keys.items():
            if et not in graph.n_edge:
                raise GraphValidationError(
                    f"edge type {et}: HeteroEdgeBlock has a model for it but the graph has edge types "
                    f"{[str(e) for e in graph.edge_types]}"
                )
            parts: list[Part] = []
            name = "HeteroEdgeBlock"
            if self.use_edges:
                parts.append((require_field(graph.edges.get(et), name, "use_edges", f"edges[{et}]"), None))
            if self.use_receiver_nodes:
                nodes = require_field(graph.nodes.get(et.dst), name, "use_receiver_nodes", f"nodes[{et.dst!r}]")
                receivers = part_index(graph, ("receivers", et), graph.receivers[et], graph.num_nodes[et.dst])
                parts.append((nodes, receivers))
            if self.use_sender_nodes:
                nodes = require_field(graph.nodes.get(et.src), name, "use_sender_nodes", f"nodes[{et.src!r}]")
                parts.append((nodes, graph.senders[et]))
            if self.use_globals:
                globals_ = require_field(graph.globals, name, "use_globals", "globals")
                graph_of_edge = part_index(graph, ("edge_graph", et), graph.edge_graph_index(et), graph.num_graphs)
                parts.append((globals_, graph_of_edge))
            edges[et] = call_model(self.models[key], parts)
        return graph.replace(edges=edges)


class HeteroNodeBlock(nn.Module):
    """Node update per node type: ``nodes[t] [N_t, F_t] -> [N_t, F_t']``.

    Model input order: ``[nodes[t], received (x), sent (x), globals]`` where ``received`` are the
    ``reducer`` aggregates of every edge type with ``dst == t`` (sorted by edge type), combined
    by ``type_combine``; likewise ``sent`` for ``src == t`` when ``use_sent_edges``.
    """

    def __init__(
        self,
        models: Mapping[str, Model],
        use_nodes: bool = True,
        use_received_edges: bool = True,
        use_sent_edges: bool = False,
        use_globals: bool = False,
        reducer: ReducerLike = "sum",
        type_combine: ReducerLike = "concat",
    ) -> None:
        super().__init__()
        if not (use_nodes or use_received_edges or use_sent_edges or use_globals):
            raise ValueError("HeteroNodeBlock: every use_* flag is False; the models would get no input")
        self.models = _node_models(models)
        self.use_nodes = use_nodes
        self.use_received_edges = use_received_edges
        self.use_sent_edges = use_sent_edges
        self.use_globals = use_globals
        self.reducer = check_reducer(reducer)
        self.type_combine = check_type_combine(type_combine)

    def forward(self, graph: HeteroGraphsTuple) -> HeteroGraphsTuple:
        nodes = dict(graph.nodes)
        edge_types = _sorted_edge_types(graph)
        name = "HeteroNodeBlock"
        for t, model in self.models.items():
            if t not in graph.n_node:
                raise GraphValidationError(
                    f"node type {t!r}: HeteroNodeBlock has a model for it but the graph has node types "
                    f"{list(graph.node_types)}"
                )
            parts: list[Part] = []
            if self.use_nodes:
                parts.append((require_field(graph.nodes.get(t), name, "use_nodes", f"nodes[{t!r}]"), None))
            if self.use_received_edges:
                received = [
                    _edges_to_nodes(graph, et, "receivers", self.reducer, name, "use_received_edges")
                    for et in edge_types
                    if et.dst == t
                ]
                parts += [(a, None) for a in combine_types(received, self.type_combine, f"received edges of {t!r}")]
            if self.use_sent_edges:
                sent = [
                    _edges_to_nodes(graph, et, "senders", self.reducer, name, "use_sent_edges")
                    for et in edge_types
                    if et.src == t
                ]
                parts += [(a, None) for a in combine_types(sent, self.type_combine, f"sent edges of {t!r}")]
            if self.use_globals:
                globals_ = require_field(graph.globals, name, "use_globals", "globals")
                parts.append(
                    (globals_, part_index(graph, ("node_graph", t), graph.node_graph_index(t), graph.num_graphs))
                )
            if not parts:
                raise GraphValidationError(
                    f"nodes[{t!r}]: HeteroNodeBlock got no input for this node type (no own features used and "
                    "no edge type arrives); set use_nodes=True or use_globals=True"
                )
            nodes[t] = call_model(model, parts)
        return graph.replace(nodes=nodes)


class HeteroGlobalBlock(nn.Module):
    """Global update ``globals [G, Fg] -> [G, Fg']`` from per-type aggregates of nodes and edges.

    Model input order: ``[(x)_t nodes aggregated per graph, (x)_r edges aggregated, globals]``
    with node types and edge types in sorted order.
    """

    def __init__(
        self,
        model: Model,
        use_nodes: bool = True,
        use_edges: bool = True,
        use_globals: bool = False,
        reducer: ReducerLike = "sum",
        type_combine: ReducerLike = "concat",
    ) -> None:
        super().__init__()
        if not (use_nodes or use_edges or use_globals):
            raise ValueError("HeteroGlobalBlock: every use_* flag is False; the model would get no input")
        self.model = model
        self.use_nodes = use_nodes
        self.use_edges = use_edges
        self.use_globals = use_globals
        self.reducer = check_reducer(reducer)
        self.type_combine = check_type_combine(type_combine)

    def forward(self, graph: HeteroGraphsTuple) -> HeteroGraphsTuple:
        parts: list[Part] = []
        G = graph.num_graphs
        name = "HeteroGlobalBlock"
        if self.use_nodes:
            aggs = []
            for t in sorted(graph.node_types):
                x = require_field(graph.nodes.get(t), name, "use_nodes", f"nodes[{t!r}]")
                aggs.append(
                    reduce_segments(
                        graph,
                        ("node_graph", t),
                        x,
                        graph.node_graph_index(t),
                        G,
                        self.reducer,
                        _counts_as(graph.n_node[t], x),
                    )
                )
            parts += [(a, None) for a in combine_types(aggs, self.type_combine, "nodes per graph")]
        if self.use_edges:
            aggs = []
            for et in _sorted_edge_types(graph):
                e = require_field(graph.edges.get(et), name, "use_edges", f"edges[{et}]")
                aggs.append(
                    reduce_segments(
                        graph,
                        ("edge_graph", et),
                        e,
                        graph.edge_graph_index(et),
                        G,
                        self.reducer,
                        _counts_as(graph.n_edge[et], e),
                    )
                )
            parts += [(a, None) for a in combine_types(aggs, self.type_combine, "edges per graph")]
        if self.use_globals:
            parts.append((require_field(graph.globals, name, "use_globals", "globals"), None))
        return graph.replace(globals=call_model(self.model, parts))


def _counts_as(counts: Tensor, like: Tensor) -> Callable[[], Tensor]:
    """``counts`` in ``like``'s dtype, converted only when a reducer asks (bound now, safe in a loop)."""
    return lambda: counts.to(like.dtype)


class HeteroGraphNetwork(nn.Module):
    """A full heterogeneous hop: ``HeteroEdgeBlock``, ``HeteroNodeBlock``, then ``HeteroGlobalBlock``.

    Args:
        edge_models: a model per edge type (``{EdgeType | (src, dst): model}``).
        node_models: a model per node type (``{name: model}``).
        global_model: model of the global update, or ``None`` to leave globals unchanged.
        reducer: ``(+)``, aggregation within an edge/node type (a name or a callable; default ``"sum"``).
        type_combine: ``(x)``, combination across types: ``concat | sum | mean | max | min`` or a
            reducer callable.
        use_globals: whether the blocks read the input globals; like :class:`GraphNetwork`, it
            applies to the global block too (``global_block_opt={"use_globals": True}`` for that one).
        edge_block_opt, node_block_opt, global_block_opt: extra keyword arguments per block.
    """

    def __init__(
        self,
        edge_models: Mapping[EdgeTypeLike, Model],
        node_models: Mapping[str, Model],
        global_model: Optional[Model] = None,
        reducer: ReducerLike = "sum",
        type_combine: ReducerLike = "concat",
        use_globals: bool = False,
        edge_block_opt: Optional[Mapping[str, Any]] = None,
        node_block_opt: Optional[Mapping[str, Any]] = None,
        global_block_opt: Optional[Mapping[str, Any]] = None,
    ) -> None:
        super().__init__()
        self.edge_block = HeteroEdgeBlock(edge_models, **{"use_globals": use_globals, **(edge_block_opt or {})})
        common = {"use_globals": use_globals, "reducer": reducer, "type_combine": type_combine}
        self.node_block = HeteroNodeBlock(node_models, **{**common, **(node_block_opt or {})})
        self.global_block = (
            None if global_model is None else HeteroGlobalBlock(global_model, **{**common, **(global_block_opt or {})})
        )

    def forward(self, graph: HeteroGraphsTuple) -> HeteroGraphsTuple:
        graph = self.node_block(self.edge_block(graph))
        return cast(HeteroGraphsTuple, graph if self.global_block is None else self.global_block(graph))


class HeteroGraphIndependent(nn.Module):
    """Apply a model to each node type's and edge type's features independently (encoders/decoders).

    Types without a model, and features that are ``None``, pass through unchanged.
    """

    def __init__(
        self,
        edge_models: Optional[Mapping[EdgeTypeLike, Model]] = None,
        node_models: Optional[Mapping[str, Model]] = None,
        global_model: Optional[Model] = None,
    ) -> None:
        super().__init__()
        self.edge_models, self._keys = _edge_models(edge_models or {})
        self.node_models = _node_models(node_models or {})
        self.global_model = global_model

    def forward(self, graph: HeteroGraphsTuple) -> HeteroGraphsTuple:
        nodes = {
            t: (self.node_models[t](x) if t in self.node_models and x is not None else x)
            for t, x in graph.nodes.items()
        }
        edges = {
            et: (self.edge_models[self._keys[et]](e) if et in self._keys and e is not None else e)
            for et, e in graph.edges.items()
        }
        globals_ = graph.globals
        if self.global_model is not None and globals_ is not None:
            globals_ = self.global_model(globals_)
        return graph.replace(nodes=nodes, edges=edges, globals=globals_)


def add_reversed_edges(
    graph: HeteroGraphsTuple, edge_types: Optional[Iterable[EdgeTypeLike]] = None, rel: Optional[str] = None
) -> HeteroGraphsTuple:
    """Add the reversed edge type for each of ``edge_types`` (default: all), for undirected relations.

    The reversed type of ``(src, dst, rel)`` is ``(dst, src, "rev_" + rel)`` (or ``rel`` if given);
    its senders and receivers are swapped and its edge features copied. Self-relations
    (``src == dst``) get a reversed type too, so each direction keeps its own model.
    """
    chosen = [EdgeType.coerce(e) for e in (graph.edge_types if edge_types is None else edge_types)]
    edges, senders, receivers, n_edge = (
        dict(graph.edges),
        dict(graph.senders),
        dict(graph.receivers),
        dict(graph.n_edge),
    )
    for et in chosen:
        if et not in graph.n_edge:
            raise GraphValidationError(
                f"edge_types: {et} is not an edge type of the graph ({list(map(str, graph.edge_types))})"
            )
        rev = et.reversed(rel)
        if rev in n_edge:  # n_edge, not graph.n_edge: two chosen types may reverse to the same one
            raise GraphValidationError(f"edge_types: the reversed type {rev} of {et} already exists")
        edges[rev] = graph.edges.get(et)
        senders[rev], receivers[rev] = graph.receivers[et], graph.senders[et]
        n_edge[rev] = graph.n_edge[et]
    return HeteroGraphsTuple(
        nodes=graph.nodes,
        n_node=graph.n_node,
        edges=edges,
        senders=senders,
        receivers=receivers,
        n_edge=n_edge,
        globals=graph.globals,
    )


def from_homogeneous(
    graph: GraphsTuple, node_type: str = "node", edge_type: EdgeTypeLike = ("node", "node")
) -> HeteroGraphsTuple:
    """A :class:`HeteroGraphsTuple` with one node type and one edge type holding ``graph``."""
    et = EdgeType.coerce(edge_type)
    if et.src != node_type or et.dst != node_type:
        raise GraphValidationError(f"edge_type: expected both ends to be node type {node_type!r}, got {et}")
    return HeteroGraphsTuple(
        nodes={node_type: graph.nodes},
        n_node={node_type: graph.n_node},
        edges={et: graph.edges},
        senders={et: graph.senders},
        receivers={et: graph.receivers},
        n_edge={et: graph.n_edge},
        globals=graph.globals,
    )
