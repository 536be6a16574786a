"""Graph network blocks for :class:`~graphblocks.GraphsTuple` (after Battaglia et al. 2018).

One message-passing hop is an edge update, then a node update, then a global update:

- ``EdgeBlock``:   ``e'_k = phi_e([e_k, v_{r_k}, v_{s_k}, u_{g(k)}])``            -> ``edges [E, Fe']``
- ``NodeBlock``:   ``v'_i = phi_v([v_i, (+)_{k: r_k=i} e'_k, (+)_{k: s_k=i} e'_k, u_{g(i)}])`` -> ``nodes [N, Fn']``
- ``GlobalBlock``: ``u'_g = phi_u([(+)_{i in g} v'_i, (+)_{k in g} e'_k, u_g])``  -> ``globals [G, Fg']``

``(+)`` is the block's ``reducer`` (``sum | mean | max | min``, empty sets give 0). The bracket
order above is the concatenation order of the model input; parts whose ``use_*`` flag is off are
left out. A model is any callable ``[rows, width] -> [rows, out]``; models with a
``forward_parts`` method (:class:`~graphblocks.MLP`) get the parts unconcatenated and avoid
building the ``[E, width]`` edge input (see :mod:`graphblocks.mlp`).

Each block returns ``graph.replace(<field>=...)``: the other fields pass through.

Where an index has a regular layout (every receiver the same in-degree, edges sorted by receiver;
equally sized graphs), aggregations are a reshape and gathers a broadcast (see
:mod:`graphblocks.layout`); any other graph takes the generic scatter/gather path.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional, Sequence, Union

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .aggregation import (
    ReducerLike,
    aggregate,
    aggregate_repeated,
    check_reducer,
    reducer_needs_counts,
    segment_counts,
)
from .graphs import AnyGraph, GraphsTuple, GraphValidationError, HeteroGraphsTuple
from .layout import graph_block_layout, graph_repeat_count
from .mlp import MLP, BlockIndex, Part, RepeatIndex, call_model, gather_part, has_forward_hooks

__all__ = [
    "EdgeBlock",
    "GlobalBlock",
    "Model",
    "NodeBlock",
    "broadcast_globals_to_edges",
    "broadcast_globals_to_nodes",
    "broadcast_receiver_nodes_to_edges",
    "broadcast_sender_nodes_to_edges",
    "edges_to_globals",
    "nodes_to_globals",
    "received_edges_to_nodes",
    "sent_edges_to_nodes",
]

#: A block model: maps the concatenated block input ``[rows, width]`` to ``[rows, out]``.
Model = Callable[[Tensor], Tensor]


def require_field(graph_field: Optional[Tensor], block: str, flag: str, field: str) -> Tensor:
    """``graph_field``, or a clear error naming the field and the ``use_*`` flag that needs it."""
    if graph_field is None:
        raise GraphValidationError(
            f"{field}: {block}({flag}=True) needs graph.{field}, got None; pass {flag}=False or set the field"
        )
    return graph_field


def _add_if_same_shape(new: Optional[Tensor], old: Optional[Tensor]) -> Optional[Tensor]:
    """``new + old`` where both are tensors of one shape (a residual connection), else ``new``."""
    # `new is old`: the hop passed the field through unchanged (e.g. a NodeBlock leaves the edges);
    # adding it to itself would double it on every hop.
    if new is not None and old is not None and new is not old and new.shape == old.shape:
        return new + old
    return new


def residual_add(out: AnyGraph, inp: AnyGraph) -> AnyGraph:
    """``out`` with ``inp`` added to every feature tensor whose shape matches (per type if hetero).

    Fields the hop passed through unchanged (the same tensor object) are left as they are.
    """
    if isinstance(out, HeteroGraphsTuple):
        assert isinstance(inp, HeteroGraphsTuple)
        return out.replace(
            nodes={t: _add_if_same_shape(v, inp.nodes.get(t)) for t, v in out.nodes.items()},
            edges={et: _add_if_same_shape(v, inp.edges.get(et)) for et, v in out.edges.items()},
            globals=_add_if_same_shape(out.globals, inp.globals),
        )
    assert isinstance(inp, GraphsTuple)
    return out.replace(
        nodes=_add_if_same_shape(out.nodes, inp.nodes),
        edges=_add_if_same_shape(out.edges, inp.edges),
        globals=_add_if_same_shape(out.globals, inp.globals),
    )


# ----------------------------------------------------------------------------- layouts


def _receivers_index(graph: GraphsTuple) -> Union[Tensor, RepeatIndex]:
    """``graph.receivers``, as a :class:`RepeatIndex` where every node receives the same number of edges in order."""
    return part_index(graph, "receivers", graph.receivers, graph.num_nodes)


def _edge_node_indices(graph: GraphsTuple) -> tuple[Union[Tensor, RepeatIndex, BlockIndex], Union[Tensor, BlockIndex]]:
    """The receiver and sender part indices: two :class:`BlockIndex` where the graphs are copies of one
    structure (see :mod:`graphblocks.layout`), else ``_receivers_index`` and ``graph.senders``."""
    receivers = _receivers_index(graph)
    layout = graph_block_layout(graph)
    if layout is None:
        return receivers, graph.senders
    times = receivers.times if isinstance(receivers, RepeatIndex) else None
    return (
        BlockIndex(graph.receivers, layout.receivers, layout.nodes, times),
        BlockIndex(graph.senders, layout.senders, layout.nodes),
    )


def _edge_graph_index(graph: GraphsTuple) -> Union[Tensor, RepeatIndex]:
    """``graph.edge_graph_index()``, as a :class:`RepeatIndex` where all graphs have the same number of edges."""
    return part_index(graph, "edge_graph", graph.edge_graph_index(), graph.num_graphs)


def _node_graph_index(graph: GraphsTuple) -> Union[Tensor, RepeatIndex]:
    """``graph.node_graph_index()``, as a :class:`RepeatIndex` where all graphs have the same number of nodes."""
    return part_index(graph, "node_graph", graph.node_graph_index(), graph.num_graphs)


def part_index(graph: AnyGraph, name: Any, index: Tensor, num_segments: int) -> Union[Tensor, RepeatIndex]:
    """``index`` as a model part index: a :class:`RepeatIndex` where it has a regular layout (cached as ``name``)."""
    times = graph_repeat_count(graph, name, index, num_segments)
    return index if times is None else RepeatIndex(index, times)


def reduce_segments(
    graph: AnyGraph,
    name: Any,
    values: Tensor,
    index: Tensor,
    num_segments: int,
    reducer: ReducerLike,
    counts: Callable[[], Optional[Tensor]],
) -> Tensor:
    """``aggregate(values, index, ...)``; a reshape where ``index`` has a regular layout (built-in reducers).

    ``counts()`` gives the rows per segment for ``mean`` (called only where needed).
    """
    if isinstance(reducer, str):
        times = graph_repeat_count(graph, name, index, num_segments)
        if times is not None:
            return aggregate_repeated(values, times, reducer)
    return aggregate(values, index, num_segments, reducer, counts=counts() if reducer_needs_counts(reducer) else None)


# ----------------------------------------------------------------------------- broadcasts


def broadcast_receiver_nodes_to_edges(graph: GraphsTuple) -> Tensor:
    """``[E, Fn]``: the features of each edge's receiver node."""
    nodes = require_field(graph.nodes, "broadcast", "use_receiver_nodes", "nodes")
    return gather_part((nodes, _receivers_index(graph)))


def broadcast_sender_nodes_to_edges(graph: GraphsTuple) -> Tensor:
    """``[E, Fn]``: the features of each edge's sender node."""
    return require_field(graph.nodes, "broadcast", "use_sender_nodes", "nodes").index_select(0, graph.senders)


def broadcast_globals_to_edges(graph: GraphsTuple) -> Tensor:
    """``[E, Fg]``: the globals of each edge's graph."""
    return gather_part((require_field(graph.globals, "broadcast", "use_globals", "globals"), _edge_graph_index(graph)))


def broadcast_globals_to_nodes(graph: GraphsTuple) -> Tensor:
    """``[N, Fg]``: the globals of each node's graph."""
    return gather_part((require_field(graph.globals, "broadcast", "use_globals", "globals"), _node_graph_index(graph)))


# ----------------------------------------------------------------------------- aggregations


def _counts(graph: GraphsTuple, name: str, index: Tensor, segments: int, like: Tensor) -> Tensor:
    """Rows per segment, cached on the graph structure (used by ``mean``)."""
    return graph.cached((name, like.dtype, like.device), lambda: segment_counts(index, segments, like.dtype))


def received_edges_to_nodes(graph: GraphsTuple, reducer: ReducerLike = "sum") -> Tensor:
    """``[N, Fe]``: the ``reducer`` of each node's in-edge features (0 for no in-edges)."""
    edges = require_field(graph.edges, "NodeBlock", "use_received_edges", "edges")
    return reduce_segments(
        graph,
        "receivers",
        edges,
        graph.receivers,
        graph.num_nodes,
        reducer,
        lambda: _counts(graph, "in_degree", graph.receivers, graph.num_nodes, edges),
    )


def sent_edges_to_nodes(graph: GraphsTuple, reducer: ReducerLike = "sum") -> Tensor:
    """``[N, Fe]``: the ``reducer`` of each node's out-edge features (0 for no out-edges)."""
    edges = require_field(graph.edges, "NodeBlock", "use_sent_edges", "edges")
    return reduce_segments(
        graph,
        "senders",
        edges,
        graph.senders,
        graph.num_nodes,
        reducer,
        lambda: _counts(graph, "out_degree", graph.senders, graph.num_nodes, edges),
    )


def nodes_to_globals(graph: GraphsTuple, reducer: ReducerLike = "sum") -> Tensor:
    """``[G, Fn]``: the ``reducer`` of each graph's node features (0 for a graph without nodes)."""
    nodes = require_field(graph.nodes, "GlobalBlock", "use_nodes", "nodes")
    return reduce_segments(
        graph,
        "node_graph",
        nodes,
        graph.node_graph_index(),
        graph.num_graphs,
        reducer,
        lambda: graph.n_node.to(nodes.dtype),
    )


def edges_to_globals(graph: GraphsTuple, reducer: ReducerLike = "sum") -> Tensor:
    """``[G, Fe]``: the ``reducer`` of each graph's edge features (0 for a graph without edges)."""
    edges = require_field(graph.edges, "GlobalBlock", "use_edges", "edges")
    return reduce_segments(
        graph,
        "edge_graph",
        edges,
        graph.edge_graph_index(),
        graph.num_graphs,
        reducer,
        lambda: graph.n_edge.to(edges.dtype),
    )


# ----------------------------------------------------------------------------- aggregating before the last layer


class LastLinearSplit(NamedTuple):
    """A ``gb.MLP`` edge model as ``last(hidden(parts))``, ``last`` a plain ``nn.Linear``."""

    model: MLP
    last: nn.Linear

    def hidden(self, parts: Sequence[Part], inplace_activation: bool = False) -> Tensor:
        """``[rows, H]``: the model up to (not including) its last linear layer.

        ``inplace_activation``: where the first module after the first linear layer is an ``nn.ReLU`` or
        ``nn.Tanh`` (whose backward reads only its output), apply it in place on the first layer's output
        (a fresh tensor that no backward reads): one ``[rows, H]`` temporary fewer, the same numbers.
        """
        x = self.model.first.forward_parts(parts)
        for i, module in enumerate(list(self.model.rest)[:-1]):
            inplace = _INPLACE_ACTIVATIONS.get(type(module)) if i == 0 and inplace_activation else None
            x = inplace(x) if inplace is not None and x._base is None else module(x)
        return x


#: Activations whose backward reads only their output: applied in place by ``LastLinearSplit.hidden``.
_INPLACE_ACTIVATIONS: dict[type, Callable[[Tensor], Tensor]] = {nn.ReLU: torch.relu_, nn.Tanh: torch.tanh_}


def split_last_linear(model: Any) -> Optional[LastLinearSplit]:
    """The split of ``model`` where it is a ``gb.MLP`` that ends in a linear layer (no ``activate_final``,
    no ``layer_norm``, at least one hidden layer), else ``None``."""
    if type(model) is not MLP or len(model.rest) == 0 or type(model.rest[-1]) is not nn.Linear:
        return None
    if has_forward_hooks(model):
        return None  # the split calls the layers directly: hooks on the model would not run
    return LastLinearSplit(model, model.rest[-1])


def aggregate_through_last_linear(
    graph: GraphsTuple, hidden: Tensor, last: nn.Linear, reducer: str, received: bool
) -> Tensor:
    """``[N, out]``: the ``reducer`` (``sum`` or ``mean``) of ``last(hidden)`` over each node's in-edges
    (``received``) or out-edges, computed as ``last`` of the reduced ``hidden`` (a linear map commutes
    with both): the last layer runs on the ``N`` node rows instead of the ``E`` edge rows (the bias as
    :func:`reduce_through_last_linear` counts it).
    """
    hidden_graph = graph.replace(edges=hidden)
    if received:
        reduced = received_edges_to_nodes(hidden_graph, reducer)
        name, degree, index = "receivers", "in_degree", graph.receivers
    else:
        reduced = sent_edges_to_nodes(hidden_graph, reducer)
        name, degree, index = "senders", "out_degree", graph.senders
    times = graph_repeat_count(graph, name, index, graph.num_nodes)
    return reduce_through_last_linear(
        reduced, last, reducer, times, lambda: _counts(graph, degree, index, graph.num_nodes, hidden)
    )


def reduce_through_last_linear(
    reduced: Tensor, last: nn.Linear, reducer: str, times: Optional[int], counts: Callable[[], Tensor]
) -> Tensor:
    """``[N, out]``: ``last`` applied to ``reduced [N, H]``, the ``sum`` or ``mean`` of a hidden layer over
    each node's edges, with the bias counted as the reduction of ``last``'s output would count it.

    ``times``: the edges per node where every node has the same number (a regular layout), else ``None``
    and ``counts()`` gives the edges per node ``[N]``. The bias is counted once per edge (``sum``) or once
    where the node has edges (``mean``), so a node without such edges gets 0, as the plain aggregation
    gives it.
    """
    bias: Optional[Tensor] = last.bias  # None for Linear(bias=False), whatever the stubs say
    if bias is None:
        return F.linear(reduced, last.weight)
    if times is not None:  # every node has `times` >= 1 such edges
        return F.linear(reduced, last.weight, bias * times if reducer == "sum" else bias)
    per_node = counts()
    if reducer != "sum":
        per_node = (per_node > 0).to(reduced.dtype)
    return F.linear(reduced, last.weight) + per_node.unsqueeze(-1) * bias


# ----------------------------------------------------------------------------- blocks


def _no_input(block: str) -> ValueError:
    return ValueError(f"{block}: every use_* flag is False; the model would get no input")


class EdgeBlock(nn.Module):
    """Edge update ``edges [E, Fe] -> [E, Fe']`` from edges, receiver/sender nodes and globals.

    Model input order: ``[edges, receiver nodes, sender nodes, globals]`` (flags off: left out).
    """

    def __init__(
        self,
        model: Model,
        use_edges: bool = True,
        use_receiver_nodes: bool = True,
        use_sender_nodes: bool = True,
        use_globals: bool = True,
    ) -> None:
        super().__init__()
        if not (use_edges or use_receiver_nodes or use_sender_nodes or use_globals):
            raise _no_input("EdgeBlock")
        self.model = model
        self.use_edges = use_edges
        self.use_receiver_nodes = use_receiver_nodes
        self.use_sender_nodes = use_sender_nodes
        self.use_globals = use_globals

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        return graph.replace(edges=call_model(self.model, self.model_parts(graph)))

    def model_parts(self, graph: GraphsTuple) -> list[Part]:
        """The model input as parts: ``[edges, receiver nodes, sender nodes, globals]`` (flags off: left out)."""
        parts: list[Part] = []
        if self.use_edges:
            parts.append((require_field(graph.edges, "EdgeBlock", "use_edges", "edges"), None))
        if self.use_receiver_nodes or self.use_sender_nodes:
            receivers, senders = _edge_node_indices(graph)
        if self.use_receiver_nodes:
            nodes = require_field(graph.nodes, "EdgeBlock", "use_receiver_nodes", "nodes")
            parts.append((nodes, receivers))
        if self.use_sender_nodes:
            parts.append((require_field(graph.nodes, "EdgeBlock", "use_sender_nodes", "nodes"), senders))
        if self.use_globals:
            globals_ = require_field(graph.globals, "EdgeBlock", "use_globals", "globals")
            parts.append((globals_, _edge_graph_index(graph)))
        return parts


class NodeBlock(nn.Module):
    """Node update ``nodes [N, Fn] -> [N, Fn']`` from nodes, aggregated in/out edges and globals.

    Model input order: ``[nodes, received edges, sent edges, globals]`` (flags off: left out).
    Edges are aggregated per node with ``reducer``; a node without such edges gets 0.
    """

    def __init__(
        self,
        model: Model,
        use_nodes: bool = True,
        use_received_edges: bool = True,
        use_sent_edges: bool = False,
        use_globals: bool = True,
        reducer: ReducerLike = "sum",
    ) -> None:
        super().__init__()
        if not (use_nodes or use_received_edges or use_sent_edges or use_globals):
            raise _no_input("NodeBlock")
        self.model = model
        self.use_nodes = use_nodes
        self.use_received_edges = use_received_edges
        self.use_sent_edges = use_sent_edges
        self.use_globals = use_globals
        self.reducer = check_reducer(reducer)

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        return graph.replace(nodes=self.updated_nodes(graph))

    def updated_nodes(
        self, graph: GraphsTuple, received_edges: Optional[Tensor] = None, sent_edges: Optional[Tensor] = None
    ) -> Tensor:
        """``[N, Fn']``: the new node features. ``received_edges`` / ``sent_edges`` ``[N, Fe]``, where
        given, stand for the aggregations of ``graph.edges`` (``GraphNetwork.forward_nodes`` computes them
        without the edge features)."""
        parts: list[Part] = []
        if self.use_nodes:
            parts.append((require_field(graph.nodes, "NodeBlock", "use_nodes", "nodes"), None))
        if self.use_received_edges:
            if received_edges is None:
                received_edges = received_edges_to_nodes(graph, self.reducer)
            parts.append((received_edges, None))
        if self.use_sent_edges:
            if sent_edges is None:
                sent_edges = sent_edges_to_nodes(graph, self.reducer)
            parts.append((sent_edges, None))
        if self.use_globals:
            globals_ = require_field(graph.globals, "NodeBlock", "use_globals", "globals")
            parts.append((globals_, _node_graph_index(graph)))
        return call_model(self.model, parts)


class GlobalBlock(nn.Module):
    """Global update ``globals [G, Fg] -> [G, Fg']`` from aggregated nodes, edges and globals.

    Model input order: ``[aggregated nodes, aggregated edges, globals]`` (flags off: left out).
    """

    def __init__(
        self,
        model: Model,
        use_nodes: bool = True,
        use_edges: bool = True,
        use_globals: bool = True,
        reducer: ReducerLike = "sum",
    ) -> None:
        super().__init__()
        if not (use_nodes or use_edges or use_globals):
            raise _no_input("GlobalBlock")
        self.model = model
        self.use_nodes = use_nodes
        self.use_edges = use_edges
        self.use_globals = use_globals
        self.reducer = check_reducer(reducer)

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        parts: list[Part] = []
        if self.use_nodes:
            parts.append((nodes_to_globals(graph, self.reducer), None))
        if self.use_edges:
            parts.append((edges_to_globals(graph, self.reducer), None))
        if self.use_globals:
            parts.append((require_field(graph.globals, "GlobalBlock", "use_globals", "globals"), None))
        return graph.replace(globals=call_model(self.model, parts))
