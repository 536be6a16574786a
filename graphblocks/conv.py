"""``GraphConv``: message passing whose messages are linear in the sender's features and the edge's.

One hop of the GraphConv class (Morris et al. 2019, "Weisfeiler and Leman go neural"; PyG's
``GraphConv``), with edge features and an arbitrary node update::

    m_k  = W_s v_{s_k} + W_e e_k                        message of edge k (linear, no bias)
    a_i  = (+)_{k: r_k = i} m_k                          sum or mean over the in-edges of node i
    v'_i = phi_v([v_i, a_i, u_{g(i)}])                   node update     -> nodes [N, Fn']
    u'_g = phi_u([(+)_{i in g} v'_i, u_g])               global update (optional) -> globals [G, Fg']

Because the message is linear and ``(+)`` is ``sum`` or ``mean``, ``a_i = W_s (+) v_s + W_e (+) e``:
the block aggregates the raw sender features ``[N, Fn]`` and edge features ``[N, Fe]`` and hands
them to ``phi_v`` as parts ``[v_i, (+) v_s, (+) e, u]``, whose first linear layer plays the role of
``W_s`` and ``W_e`` (the same function class, without a redundant product of two linear maps). With
``node_model = nn.Linear`` and no edge features this is exactly PyG's ``GraphConv``
(``W_1 v_i + W_2 (+) v_j``); a :class:`~graphblocks.MLP` node model adds a nonlinearity after the
aggregation, as the node update of :class:`~graphblocks.GraphNetwork`. There is no per-edge
nonlinearity, so the edges never pass through a model and are returned unchanged.

Cost: ``O(E F)`` memory traffic for the aggregations and ``O(N)`` model rows, against
``GraphNetwork``'s edge model on ``E`` rows. Where every graph of the batch is *complete* (all
``n (n - 1)`` ordered pairs of its ``n`` nodes, no self loops, each once: a fully connected swarm), the
sender aggregation is ``(S_g - v_i)`` (``sum``) or ``(S_g - v_i) / (n - 1)`` (``mean``) with ``S_g``
the sum over the graph's nodes: ``O(N)``, no gather over the edges. The layout is detected once per
graph structure and cached (see :mod:`graphblocks.layout`; off under ``gb.fast_paths(False)``, and
under ``torch.compile`` unless an eager call cached it: unlike the blocks' fast paths it stays on in
compiled code, where it measured 1.3-1.6x faster than the generic path); results equal the generic
path up to float rounding.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from .aggregation import ReducerLike, check_reducer
from .blocks import GlobalBlock, Model, _node_graph_index, received_edges_to_nodes, require_field
from .graphs import GraphsTuple, is_tracing
from .layout import graph_block_layout
from .mlp import Part, call_model

__all__ = ["GraphConv", "complete_graph_size"]

#: the reducers that commute with a linear message
LINEAR_REDUCERS = ("sum", "mean")


def _is_complete(graph: GraphsTuple) -> Optional[int]:
    layout = graph_block_layout(graph, changes_algorithm=True)
    if layout is None:
        return None
    n, receivers, senders = layout.nodes, layout.receivers, layout.senders
    if n < 2 or receivers.shape[0] != n * (n - 1):
        return None
    pairs = receivers * n + senders
    distinct = torch.unique(pairs).shape[0] == pairs.shape[0]
    return n if distinct and bool((receivers != senders).all()) else None


def complete_graph_size(graph: GraphsTuple) -> Optional[int]:
    """``n`` where every graph of ``graph`` has ``n >= 2`` nodes and all ``n (n - 1)`` ordered pairs of
    them as edges (no self loops, no duplicates; any edge order), else ``None``.

    Detected once per graph structure (one host sync) and cached on it under ``("complete_graph",)``;
    ``None`` when the fast paths are off, and under ``torch.compile`` unless an eager call cached it.
    """
    if graph_block_layout(graph, changes_algorithm=True) is None:  # None when the fast paths are off
        return None
    key = ("complete_graph",)
    if is_tracing(graph.senders):
        size: Optional[int] = graph.peek_cached(key)
        return size
    return graph.cached(key, lambda: _is_complete(graph))


def aggregate_senders(graph: GraphsTuple, nodes: Tensor, reducer: str) -> Tensor:
    """``[N, F]``: the ``reducer`` (``sum`` or ``mean``) of ``nodes [N, F]`` over each node's in-edges'
    senders (0 for a node without in-edges); ``O(N)`` on complete graphs (module docstring)."""
    n = complete_graph_size(graph)
    if n is not None:
        per_graph = nodes.reshape(-1, n, nodes.shape[-1])
        others = (per_graph.sum(1, keepdim=True) - per_graph).reshape(nodes.shape)
        return others if reducer == "sum" else others / (n - 1)
    return received_edges_to_nodes(graph.replace(edges=nodes.index_select(0, graph.senders)), reducer)


class GraphConv(nn.Module):
    """A hop whose messages are linear in sender and edge features (see the module docstring).

    Args:
        node_model: ``phi_v``, input ``[v_i, (+) v_s, (+) e, u]`` (parts whose flag is off left out)
            ``[N, 2 Fn + Fe + Fg] -> [N, Fn']``; a :class:`~graphblocks.MLP` gets them as parts.
        global_model: ``phi_u`` on ``[(+)_graph v', u]`` ``-> [G, Fg']``, or ``None`` to leave the
            globals unchanged.
        reducer: ``"sum"`` or ``"mean"`` (the reducers a linear message commutes with); it
            aggregates the messages and, in the global update, the nodes.
        use_edges: the messages read the edge features (needs ``graph.edges``).
        use_globals: the node (and global) update reads the input globals (needs ``graph.globals``).

    ``forward(graph) -> graph`` with new ``nodes`` (and ``globals``); edges, senders and receivers
    pass unchanged.
    """

    def __init__(
        self,
        node_model: Model,
        global_model: Optional[Model] = None,
        reducer: ReducerLike = "mean",
        use_edges: bool = True,
        use_globals: bool = False,
    ) -> None:
        super().__init__()
        if not isinstance(reducer, str) or check_reducer(reducer) not in LINEAR_REDUCERS:
            raise ValueError(
                f"reducer: GraphConv needs one of {LINEAR_REDUCERS} (a linear message commutes only with "
                f"those), got {reducer!r}; for max/min use GraphNetwork"
            )
        self.node_model = node_model
        self.reducer: str = reducer
        self.use_edges = use_edges
        self.use_globals = use_globals
        self.global_block = (
            None
            if global_model is None
            else GlobalBlock(global_model, use_edges=False, use_globals=use_globals, reducer=reducer)
        )

    def updated_nodes(self, graph: GraphsTuple) -> Tensor:
        """``[N, Fn']``: the new node features (no global update)."""
        nodes = require_field(graph.nodes, "GraphConv", "nodes", "nodes")
        parts: list[Part] = [(nodes, None), (aggregate_senders(graph, nodes, self.reducer), None)]
        if self.use_edges:
            require_field(graph.edges, "GraphConv", "use_edges", "edges")
            parts.append((received_edges_to_nodes(graph, self.reducer), None))
        if self.use_globals:
            globals_ = require_field(graph.globals, "GraphConv", "use_globals", "globals")
            parts.append((globals_, _node_graph_index(graph)))
        return call_model(self.node_model, parts)

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        out = graph.replace(nodes=self.updated_nodes(graph))
        return out if self.global_block is None else self.global_block(out)
