"""Composite modules: ``GraphNetwork``, ``GraphIndependent`` and ``Stack``.

- ``GraphNetwork``: one full message-passing hop (edge, then node, then global block).
- ``GraphIndependent``: each field through its own model, no message passing (encoders, decoders).
- ``Stack``: blocks run hop after hop, with optional residual connections and shared weights.

``Stack`` and the residual helper work on :class:`~graphblocks.GraphsTuple` and
:class:`~graphblocks.HeteroGraphsTuple` alike.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Optional, Sequence, Union, cast

import torch
from torch import Tensor, nn

from .aggregation import ReducerLike
from .blocks import (
    EdgeBlock,
    GlobalBlock,
    LastLinearSplit,
    Model,
    NodeBlock,
    _add_if_same_shape,
    aggregate_through_last_linear,
    residual_add,
    split_last_linear,
)
from .graphs import AnyGraph, GraphsTuple, HeteroGraphsTuple
from .hetero import HeteroGraphNetwork
from .layout import fast_paths_enabled, graph_repeat_count
from .mlp import has_forward_hooks

__all__ = ["GraphIndependent", "GraphNetwork", "Stack", "residual_add"]


class GraphNetwork(nn.Module):
    """A full graph network hop: ``EdgeBlock``, then ``NodeBlock``, then ``GlobalBlock``.

    Args:
        edge_model: model of the edge update (input ``[edges, receiver nodes, sender nodes, globals]``).
        node_model: model of the node update (input ``[nodes, received edges, globals]``).
        global_model: model of the global update, or ``None`` to leave globals unchanged.
        reducer: aggregation used by the node and global blocks: ``sum | mean | max | min`` or a
            callable (see :data:`~graphblocks.SegmentReduceFn`). Default ``"sum"``, as the blocks
            and graph_nets.
        use_globals: whether the blocks read the input globals (needs ``graph.globals``). It
            applies to all three blocks, the global block included: with the default ``False`` the
            global update sees only the aggregated nodes and edges. To let only the global block
            read them, pass ``global_block_opt={"use_globals": True}``.
        edge_block_opt, node_block_opt, global_block_opt: extra keyword arguments of each block
            (the ``use_*`` flags), overriding the defaults above.

    ``forward(graph) -> graph`` with new ``edges``, ``nodes`` (and ``globals``).
    """

    def __init__(
        self,
        edge_model: Model,
        node_model: Model,
        global_model: Optional[Model] = None,
        reducer: ReducerLike = "sum",
        use_globals: bool = False,
        edge_block_opt: Optional[Mapping[str, Any]] = None,
        node_block_opt: Optional[Mapping[str, Any]] = None,
        global_block_opt: Optional[Mapping[str, Any]] = None,
    ) -> None:
        super().__init__()
        self.edge_block = EdgeBlock(edge_model, **{"use_globals": use_globals, **(edge_block_opt or {})})
        self.node_block = NodeBlock(
            node_model, **{"use_globals": use_globals, "reducer": reducer, **(node_block_opt or {})}
        )
        self.global_block = (
            None
            if global_model is None
            else GlobalBlock(
                global_model, **{"use_globals": use_globals, "reducer": reducer, **(global_block_opt or {})}
            )
        )

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        graph = self.node_block(self.edge_block(graph))
        return cast(GraphsTuple, graph if self.global_block is None else self.global_block(graph))

    def forward_nodes(self, graph: GraphsTuple) -> Tensor:
        """``[N, Fn']``: ``self(graph).nodes``, computing only what the node update reads.

        No global update (it runs after the node update), no edge update where the node block reads no
        edges, and where the edge model is a ``gb.MLP`` ending in a linear layer and the node block
        aggregates with ``sum`` or ``mean``, that last layer applied after the aggregation, on the ``N``
        node rows instead of the ``E`` edge rows (equal up to float rounding; for a model that reads
        only the nodes of the last hop, as a policy head does), and a ReLU or tanh after its first layer
        runs in place. ``gb.fast_paths(False)`` computes ``self(graph).nodes`` instead.
        """
        node_block = self.node_block
        if not (node_block.use_received_edges or node_block.use_sent_edges):
            return node_block.updated_nodes(graph)
        split = split_last_linear(self.edge_block.model)
        if split is None or node_block.reducer not in ("sum", "mean") or not fast_paths_enabled():
            return node_block.updated_nodes(self.edge_block(graph))
        hidden = split.hidden(self.edge_block.model_parts(graph), inplace_activation=True)
        return self._nodes_from_hidden(graph, hidden, split)

    def _nodes_from_hidden(self, graph: GraphsTuple, hidden: Tensor, split: LastLinearSplit) -> Tensor:
        """``[N, Fn']``: the node update from the edge model's hidden layer ``hidden [E, H]``, aggregated
        before the last linear layer (``sum`` / ``mean`` commute with it), which then runs on node rows."""
        node_block = self.node_block
        reducer = str(node_block.reducer)
        received = (
            aggregate_through_last_linear(graph, hidden, split.last, reducer, received=True)
            if node_block.use_received_edges
            else None
        )
        sent = (
            aggregate_through_last_linear(graph, hidden, split.last, reducer, received=False)
            if node_block.use_sent_edges
            else None
        )
        return node_block.updated_nodes(graph, received, sent)

    def forward_residual(self, graph: GraphsTuple) -> GraphsTuple:
        """``residual_add(self(graph), graph)``: one residual hop, as ``Stack(residual=True)`` runs it.

        Where the fast paths are on, the hop has no global model, the edge model is a ``gb.MLP`` ending in
        a linear layer whose output width is that of ``graph.edges`` and the node block aggregates with
        ``sum`` or ``mean`` over a regular layout (every node the same number of in-edges, sorted: see
        :mod:`graphblocks.layout`; on other graphs it measured no faster), the edge residual is folded
        into that last layer (the new edges are ``edges + bias + hidden @ W^T``, one buffer), the node
        block aggregates the edge model's hidden layer and applies the last layer on the ``N`` node rows
        (as :meth:`forward_nodes`), and a ReLU or tanh after the first layer runs in place: the edge
        update's own output ``[E, Fe]`` is never built. The same numbers up to float rounding; any other
        hop (or forward hooks on it) takes ``residual_add(self(graph), graph)``.
        """
        split = self._residual_fold(graph)
        if split is None:
            out = residual_add(self(graph), graph)
            assert isinstance(out, GraphsTuple)
            return out
        edges = graph.edges
        assert edges is not None  # checked by _residual_fold
        hidden = split.hidden(self.edge_block.model_parts(graph), inplace_activation=True)
        nodes = self._nodes_from_hidden(graph, hidden, split)
        bias: Optional[Tensor] = split.last.bias  # None for Linear(bias=False), whatever the stubs say
        # A fresh buffer (add's backward reads no output), so the in-place addmm_ is safe for autograd.
        start = edges.clone() if bias is None else torch.add(edges, bias)
        new_edges = start.addmm_(hidden, split.last.weight.t())
        return graph.replace(nodes=_add_if_same_shape(nodes, graph.nodes), edges=new_edges)

    def _residual_fold(self, graph: GraphsTuple) -> Optional[LastLinearSplit]:
        """The edge model's split where :meth:`forward_residual` can fold the edge residual, else ``None``."""
        if not fast_paths_enabled() or self.global_block is not None or not isinstance(graph, GraphsTuple):
            return None
        edges = graph.edges
        split = split_last_linear(self.edge_block.model)
        if edges is None or split is None or edges.dim() != 2:
            return None
        last = split.last
        if edges.shape[1] != last.out_features or edges.dtype != last.weight.dtype:
            return None
        node_block = self.node_block
        if (node_block.use_received_edges or node_block.use_sent_edges) and node_block.reducer not in ("sum", "mean"):
            return None
        # Measured faster where the aggregation is a reshape (a regular layout), not on irregular graphs
        # (the sparse workload of bench/bench_graphblocks.py: 1.02x the unfolded hop).
        if (
            node_block.use_received_edges
            and graph_repeat_count(graph, "receivers", graph.receivers, graph.num_nodes) is None
        ):
            return None
        if node_block.use_sent_edges and graph_repeat_count(graph, "senders", graph.senders, graph.num_nodes) is None:
            return None
        if type(self).forward is not GraphNetwork.forward or has_forward_hooks(self):
            return None  # a subclass's forward, or hooks that expect the blocks to be called
        return split


class GraphIndependent(nn.Module):
    """Apply a model to each field independently: ``edges -> edge_model(edges)`` and so on.

    A ``None`` model leaves its field unchanged. Shapes: ``[E, Fe] -> [E, Fe']``,
    ``[N, Fn] -> [N, Fn']``, ``[G, Fg] -> [G, Fg']``; a field that is ``None`` stays ``None``.
    """

    def __init__(
        self,
        edge_model: Optional[Model] = None,
        node_model: Optional[Model] = None,
        global_model: Optional[Model] = None,
    ) -> None:
        super().__init__()
        self.edge_model = edge_model
        self.node_model = node_model
        self.global_model = global_model

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        fields = {}
        for name, model in (("edges", self.edge_model), ("nodes", self.node_model), ("globals", self.global_model)):
            value = getattr(graph, name)
            if model is not None and value is not None:
                fields[name] = model(value)
        return graph.replace(**fields)


class Stack(nn.Module):
    """Run blocks hop after hop: ``graph -> block_1 -> block_2 -> ... -> graph``.

    Build it from a list of blocks (each its own weights), or from a factory:
    ``Stack.from_factory(make_block, num_hops, shared=False)`` calls ``make_block()`` once per
    hop (``shared=False``) or once for all hops (``shared=True``: the same weights every hop).

    Args:
        blocks: the modules of the hops, each ``graph -> graph``.
        num_hops: with a single block, how many times to apply it (shared weights).
        residual: add each hop's input to its output for every feature whose shape matches.
        return_all: return the list of every hop's output ``[graph_1, ..., graph_H]`` (after the
            residual add; empty for 0 hops) instead of the last graph, for a loss on every hop.
    """

    def __init__(
        self,
        blocks: Sequence[nn.Module],
        num_hops: Optional[int] = None,
        residual: bool = True,
        return_all: bool = False,
    ) -> None:
        super().__init__()
        blocks = list(blocks)
        if num_hops is None:
            num_hops = len(blocks)
        elif len(blocks) == 1:
            pass  # one block applied num_hops times
        elif len(blocks) != num_hops:
            raise ValueError(
                f"num_hops: expected {len(blocks)} (the number of blocks) or a single block, got {num_hops}"
            )
        if num_hops < 0:
            raise ValueError(f"num_hops: expected >= 0, got {num_hops}")
        self.blocks = nn.ModuleList(blocks)
        self.num_hops = num_hops
        self.residual = residual
        self.return_all = return_all

    @classmethod
    def from_factory(
        cls,
        make_block: Callable[[], nn.Module],
        num_hops: int,
        shared: bool = False,
        residual: bool = True,
        return_all: bool = False,
    ) -> Stack:
        """A stack of ``num_hops`` hops from ``make_block()``: new weights per hop unless ``shared``."""
        if num_hops < 0:
            raise ValueError(f"num_hops: expected >= 0, got {num_hops}")
        if shared:
            return cls([make_block()] if num_hops else [], num_hops=num_hops, residual=residual, return_all=return_all)
        return cls([make_block() for _ in range(num_hops)], residual=residual, return_all=return_all)

    @property
    def shared(self) -> bool:
        return len(self.blocks) == 1 and self.num_hops > 1

    def _hop(self, hop: int, graph: AnyGraph) -> AnyGraph:
        """Hop ``hop`` on ``graph``, with the residual add (a ``GraphNetwork`` hop folds it where it can)."""
        block = self.blocks[0] if len(self.blocks) == 1 else self.blocks[hop]
        if not self.residual:
            out: AnyGraph = block(graph)
            return out
        if isinstance(block, GraphNetwork) and isinstance(graph, GraphsTuple):
            return block.forward_residual(graph)
        if isinstance(block, HeteroGraphNetwork) and isinstance(graph, HeteroGraphsTuple):
            return block.forward_residual(graph)
        return residual_add(block(graph), graph)

    def forward_nodes(self, graph: AnyGraph) -> Union[Tensor, Mapping[str, Optional[Tensor]], None]:
        """The node features of the last hop's output (``self(graph).nodes``, or of the last graph with
        ``return_all``), the last hop computing only what they need where it is a ``GraphNetwork``
        (see :meth:`GraphNetwork.forward_nodes`): for a model that reads only the final nodes.

        ``[N, Fn']`` for a :class:`GraphsTuple`, ``{node type: [N_t, F_t] or None}`` for a hetero graph,
        ``None`` where the graph has no node features (a stack of zero hops passes them through)."""
        if self.num_hops == 0:
            return graph.nodes
        for hop in range(self.num_hops - 1):
            graph = self._hop(hop, graph)
        last = self.blocks[-1]
        if isinstance(last, HeteroGraphNetwork) and isinstance(graph, HeteroGraphsTuple):
            typed = last.forward_nodes(graph)
            if not self.residual:
                return typed
            return {t: _add_if_same_shape(v, graph.nodes.get(t)) for t, v in typed.items()}
        if not isinstance(last, GraphNetwork) or not isinstance(graph, GraphsTuple):
            out = last(graph)
            return (residual_add(out, graph) if self.residual else out).nodes
        nodes = last.forward_nodes(graph)
        return _add_if_same_shape(nodes, graph.nodes) if self.residual else nodes

    def forward(self, graph: AnyGraph) -> Union[AnyGraph, list[AnyGraph]]:
        outputs = []
        for hop in range(self.num_hops):
            graph = self._hop(hop, graph)
            if self.return_all:
                outputs.append(graph)
        return outputs if self.return_all else graph
