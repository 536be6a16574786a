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

import torch
from torch import Tensor, nn

from .aggregation import REDUCERS, ReducerLike, check_reducer, combine, segment_counts
from .blocks import (
    Model,
    _add_if_same_shape,
    part_index,
    reduce_segments,
    reduce_through_last_linear,
    require_field,
    residual_add,
    split_last_linear,
)
from .graphs import (
    EdgeType,
    EdgeTypeLike,
    EdgeTypeMapping,
    GraphsTuple,
    GraphValidationError,
    HeteroGraphsTuple,
    edge_type_key,
)
from .layout import fast_paths_enabled, graph_repeat_count, hetero_block_layout
from .mlp import BlockIndex, Part, RepeatIndex, call_model, has_forward_hooks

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


class _Callable(nn.Module):
    """Holds a plain callable model so it can sit in a ``ModuleDict``."""

    def __init__(self, fn: Callable[[Tensor], Tensor]) -> None:
        super().__init__()
        self.fn = fn

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = self.fn(x)
        return out


def _as_module(model: Model) -> nn.Module:
    return model if isinstance(model, nn.Module) else _Callable(model)


def _edge_models(models: EdgeTypeMapping[Model]) -> tuple[nn.ModuleDict, dict[EdgeType, str]]:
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
    index, rows = _side(graph, et, side)
    return reduce_segments(graph, (side, et), edges, index, rows, reducer, _counts_of(graph, et, side, edges))


def _side(graph: HeteroGraphsTuple, et: EdgeType, side: str) -> tuple[Tensor, int]:
    """The index ``[E_et]`` of edge type ``et`` on ``side`` (``"receivers"`` | ``"senders"``), and its node count."""
    return getattr(graph, side)[et], graph.num_nodes[et.dst if side == "receivers" else et.src]


def _through_last_linear(
    graph: HeteroGraphsTuple, et: EdgeType, side: str, hidden: Tensor, last: nn.Linear, reducer: str
) -> Tensor:
    """``[N_t, out]``: the ``reducer`` of ``last(hidden)`` over edge type ``et`` onto its ``side`` nodes,
    computed as ``last`` of the reduced ``hidden [E_et, H]`` (the bias counted as
    :func:`~graphblocks.blocks.reduce_through_last_linear` counts it)."""
    index, rows = _side(graph, et, side)
    counts = _counts_of(graph, et, side, hidden)
    reduced = reduce_segments(graph, (side, et), hidden, index, rows, reducer, counts)
    times = graph_repeat_count(graph, (side, et), index, rows)
    return reduce_through_last_linear(reduced, last, reducer, times, counts)


def _foldable(graph: HeteroGraphsTuple, et: EdgeType, sides: list[str], old: Optional[Tensor], last: nn.Linear) -> bool:
    """Whether the residual of edge type ``et`` folds into ``last`` (its edges ``old [E, F]`` of ``last``'s
    width and dtype) and its aggregates onto ``sides`` are over a regular layout (where the fold pays)."""
    if old is None or old.dim() != 2 or old.shape[1] != last.out_features or old.dtype != last.weight.dtype:
        return False
    for side in sides:
        index, rows = _side(graph, et, side)
        if graph_repeat_count(graph, (side, et), index, rows) is None:
            return False
    return True


def _counts_of(graph: HeteroGraphsTuple, et: EdgeType, side: str, like: Tensor) -> Callable[[], Tensor]:
    """Rows per ``side`` node of edge type ``et``, in ``like``'s dtype, cached on the structure."""
    index, rows = _side(graph, et, side)
    return lambda: graph.cached((side, et, like.dtype, like.device), lambda: segment_counts(index, rows, like.dtype))


class HeteroEdgeBlock(nn.Module):
    """Edge update per edge type: ``edges[r] [E_r, F_r] -> [E_r, F_r']``.

    Model input order: ``[edges[r], nodes[r.dst][receivers], nodes[r.src][senders], globals]``.
    """

    def __init__(
        self,
        models: EdgeTypeMapping[Model],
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
            edges[et] = call_model(self.models[key], self.model_parts(graph, et))
        return graph.replace(edges=edges)

    def model_parts(self, graph: HeteroGraphsTuple, et: EdgeType) -> list[Part]:
        """The model input of edge type ``et`` as parts ``[edges, receiver nodes, sender nodes, globals]``
        (those whose ``use_*`` flag is on; see :mod:`graphblocks.mlp`): the node parts as
        :class:`~graphblocks.BlockIndex` where the graphs are copies of one structure of this edge type."""
        if et not in graph.n_edge:
            raise GraphValidationError(
                f"edge type {et}: HeteroEdgeBlock has a model for it but the graph has edge types "
                f"{[str(e) for e in graph.edge_types]}"
            )
        parts: list[Part] = []
        name = "HeteroEdgeBlock"
        if self.use_edges:
            parts.append((require_field(graph.edges.get(et), name, "use_edges", f"edges[{et}]"), None))
        receivers: Union[Tensor, RepeatIndex, BlockIndex] = graph.receivers[et]
        senders: Union[Tensor, BlockIndex] = graph.senders[et]
        if self.use_receiver_nodes or self.use_sender_nodes:
            receivers = part_index(graph, ("receivers", et), graph.receivers[et], graph.num_nodes[et.dst])
            layout = hetero_block_layout(graph, et)
            if layout is not None:
                times = receivers.times if isinstance(receivers, RepeatIndex) else None
                receivers = BlockIndex(graph.receivers[et], layout.receivers, layout.nodes, times)
                senders = BlockIndex(graph.senders[et], layout.senders, layout.source_nodes)
        if self.use_receiver_nodes:
            nodes = require_field(graph.nodes.get(et.dst), name, "use_receiver_nodes", f"nodes[{et.dst!r}]")
            parts.append((nodes, receivers))
        if self.use_sender_nodes:
            nodes = require_field(graph.nodes.get(et.src), name, "use_sender_nodes", f"nodes[{et.src!r}]")
            parts.append((nodes, senders))
        if self.use_globals:
            globals_ = require_field(graph.globals, name, "use_globals", "globals")
            graph_of_edge = part_index(graph, ("edge_graph", et), graph.edge_graph_index(et), graph.num_graphs)
            parts.append((globals_, graph_of_edge))
        return parts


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
        return graph.replace(nodes=self.updated_nodes(graph))

    def updated_nodes(
        self, graph: HeteroGraphsTuple, aggregates: Optional[Mapping[tuple[str, EdgeType], Tensor]] = None
    ) -> dict[str, Optional[Tensor]]:
        """The ``nodes`` dict of ``self(graph)``: every node type with a model updated, the others as they are.

        ``aggregates``: ``{("receivers" | "senders", edge type): [N_t, F]}``, aggregates of edge types
        computed elsewhere (by :meth:`HeteroGraphNetwork.forward_nodes`, from the edge model's hidden
        layer); every other aggregate is reduced from ``graph.edges``.
        """
        nodes = dict(graph.nodes)
        edge_types = _sorted_edge_types(graph)
        name = "HeteroNodeBlock"
        given = aggregates or {}

        def aggregated(et: EdgeType, side: str, flag: str) -> Tensor:
            if (side, et) in given:
                return given[(side, et)]
            return _edges_to_nodes(graph, et, side, self.reducer, name, flag)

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
                received = [aggregated(et, "receivers", "use_received_edges") for et in edge_types if et.dst == t]
                parts += [(a, None) for a in combine_types(received, self.type_combine, f"received edges of {t!r}")]
            if self.use_sent_edges:
                sent = [aggregated(et, "senders", "use_sent_edges") for et in edge_types if et.src == t]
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
        return nodes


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
        edge_models: EdgeTypeMapping[Model],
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

    def forward_nodes(self, graph: HeteroGraphsTuple) -> dict[str, Optional[Tensor]]:
        """``{node type: [N_t, F_t']}``: ``self(graph).nodes``, computing only what the node update reads.

        As :meth:`GraphNetwork.forward_nodes`, per edge type: no global update, no edge update of an edge
        type whose aggregate no node model reads, and where its edge model is a ``gb.MLP`` ending in a
        linear layer and the reducer is ``sum`` or ``mean``, that last layer applied after the
        aggregation, on the node rows (equal up to float rounding). ``gb.fast_paths(False)`` computes
        ``self(graph).nodes`` instead.
        """
        node_block = self.node_block
        if not (node_block.use_received_edges or node_block.use_sent_edges):
            return node_block.updated_nodes(graph)
        if not fast_paths_enabled() or node_block.reducer not in ("sum", "mean"):
            return node_block.updated_nodes(self.edge_block(graph))
        _, aggregates = self._edge_updates(graph, residual=False)
        return node_block.updated_nodes(graph, aggregates)

    def forward_residual(self, graph: HeteroGraphsTuple) -> HeteroGraphsTuple:
        """``residual_add(self(graph), graph)``: one residual hop, as ``Stack(residual=True)`` runs it.

        As :meth:`GraphNetwork.forward_residual`, per edge type: where the fast paths are on, the hop has no
        global model and the node block reduces with ``sum`` or ``mean``, an edge type whose model is a
        ``gb.MLP`` ending in a linear layer of its edges' width, and whose aggregates the node models read
        over a regular layout, gets its new edges as ``edges + bias + hidden @ W^T`` (one buffer) and its
        aggregates from the hidden layer (the last layer on the node rows). Every other edge type, and any
        other hop, is computed as ``residual_add`` computes it; the same numbers up to float rounding.
        """
        node_block = self.node_block
        if (
            not fast_paths_enabled()
            or self.global_block is not None
            or type(self).forward is not HeteroGraphNetwork.forward
            or has_forward_hooks(self)
            or (node_block.use_received_edges or node_block.use_sent_edges)
            and node_block.reducer not in ("sum", "mean")
        ):
            out = residual_add(self(graph), graph)
            assert isinstance(out, HeteroGraphsTuple)
            return out
        edges, aggregates = self._edge_updates(graph, residual=True)
        nodes = node_block.updated_nodes(graph, aggregates)
        return graph.replace(
            nodes={t: _add_if_same_shape(v, graph.nodes.get(t)) for t, v in nodes.items()}, edges=edges
        )

    def _edge_updates(
        self, graph: HeteroGraphsTuple, residual: bool
    ) -> tuple[dict[EdgeType, Optional[Tensor]], dict[tuple[str, EdgeType], Tensor]]:
        """The edge update of every edge type with a model and the aggregates the node models read of it.

        Returns ``(edges, aggregates)``: ``edges`` the graph's edges dict with each updated type replaced
        (plus its input where ``residual``; ``residual=False`` leaves out the edge types whose update
        needs no computing), ``aggregates`` ``{(side, edge type): [N_t, F]}`` as
        :meth:`HeteroNodeBlock.updated_nodes` takes them. Needs a ``sum`` or ``mean`` reducer.
        """
        node_block = self.node_block
        reducer = str(node_block.reducer)
        updated = set(node_block.models)
        edges = dict(graph.edges)
        aggregates: dict[tuple[str, EdgeType], Tensor] = {}
        for et, key in self.edge_block._keys.items():
            sides = [
                side
                for side, used, node_type in (
                    ("receivers", node_block.use_received_edges, et.dst),
                    ("senders", node_block.use_sent_edges, et.src),
                )
                if used and node_type in updated
            ]
            if not sides and not residual:
                continue  # no node model reads this edge type's update
            model = self.edge_block.models[key]
            parts = self.edge_block.model_parts(graph, et)
            split = split_last_linear(model)
            old = graph.edges.get(et)
            if split is not None and residual and not _foldable(graph, et, sides, old, split.last):
                split = None
            if split is None:
                new = call_model(model, parts)
                updated_graph = graph.replace(edges={**graph.edges, et: new})
                for side in sides:
                    flag = "use_received_edges" if side == "receivers" else "use_sent_edges"
                    aggregates[(side, et)] = _edges_to_nodes(updated_graph, et, side, reducer, "HeteroNodeBlock", flag)
                edges[et] = _add_if_same_shape(new, old) if residual else new
                continue
            hidden = split.hidden(parts, inplace_activation=True)
            for side in sides:
                aggregates[(side, et)] = _through_last_linear(graph, et, side, hidden, split.last, reducer)
            if residual:
                assert old is not None  # checked above
                bias: Optional[Tensor] = split.last.bias  # None for Linear(bias=False)
                # A fresh buffer (add's backward reads no output), so the in-place addmm_ is safe for autograd.
                start = old.clone() if bias is None else torch.add(old, bias)
                edges[et] = start.addmm_(hidden, split.last.weight.t())
        return edges, aggregates


class HeteroGraphIndependent(nn.Module):
    """Apply a model to each node type's and edge type's features independently (encoders/decoders).

    Types without a model, and features that are ``None``, pass through unchanged.
    """

    def __init__(
        self,
        edge_models: Optional[EdgeTypeMapping[Model]] = None,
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
