"""Attention over graph edges: ``AttentionBlock``, ``GAT``, ``HeteroAttentionBlock``, ``SelfAttention``,
and the learned reducer ``AttentionReducer``.

An attention hop updates every node from its in-edges, weighting each edge's value by a softmax
of edge logits over the node's in-edges (``H`` heads, ``F`` features per head):

- logits:  ``a_k = phi_a([e_k, v_{r_k}, v_{s_k}, u_{g(k)}])``                ``[E, H]``
- values:  ``m_k = phi_m([e_k, v_{r_k}, v_{s_k}, u_{g(k)}])``                ``[E, H * F]`` or ``[E, H, F]``
- weights: ``alpha_k = exp(a_k) / sum_{q: r_q = r_k} exp(a_q)``             ``[E, H]`` (:func:`segment_softmax`)
- attended: ``att_i = sum_{k: r_k = i} alpha_k * m_k``                       ``[N, H, F]``, heads concatenated
  ``[N, H * F]`` or averaged ``[N, F]`` (``head_combine``)
- node update: ``v'_i = phi_v([v_i, att_i, u_{g(i)}])``, or ``v'_i = att_i`` without a node model.

The bracket order is the concatenation order of each model's input (parts whose ``use_*`` flag is
off are left out; the logit and value models have their own flags). Models with ``forward_parts``
(:class:`~graphblocks.MLP`, :class:`~graphblocks.ConcatLinear`) get the parts unconcatenated, so
node parts are projected on their ``N`` rows before being gathered to the ``E`` edges. The weights
of a node's in-edges sum to 1 per head; a node without in-edges gets ``att_i = 0``.

:class:`GAT` is the classic layer (GATv1 and GATv2) built from :class:`AttentionBlock`;
:class:`HeteroAttentionBlock` is the typed version (one softmax over all in-edges of a node, across
edge types); :class:`SelfAttention` is graph_nets' ``modules.SelfAttention`` (dot-product
attention with given per-node queries, keys and values).
"""

from __future__ import annotations

from typing import Mapping, NamedTuple, Optional, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .aggregation import aggregate
from .blocks import Model, require_field
from .graphs import EdgeType, EdgeTypeLike, EdgeTypeMapping, GraphsTuple, GraphValidationError, HeteroGraphsTuple
from .hetero import _edge_models, _node_models
from .mlp import Part, call_model, gather_part
from .segment_ops import segment_softmax

__all__ = [
    "AttentionBlock",
    "AttentionReducer",
    "GAT",
    "GATLogits",
    "HEAD_COMBINES",
    "HeteroAttentionBlock",
    "SelfAttention",
    "attend",
]

HEAD_COMBINES: tuple[str, ...] = ("concat", "mean")

# ----------------------------------------------------------------------------- shared pieces


class _EdgeInputs(NamedTuple):
    """Which parts an edge-level model (logits or values) reads, in this order."""

    edges: bool
    receiver_nodes: bool
    sender_nodes: bool
    globals: bool


def _check_options(
    block: str,
    num_heads: int,
    head_combine: str,
    attention_dropout: float,
    logit_inputs: _EdgeInputs,
    value_inputs: _EdgeInputs,
) -> None:
    if isinstance(num_heads, bool) or not isinstance(num_heads, int) or num_heads < 1:
        raise ValueError(f"num_heads: expected a positive int, got {num_heads!r}")
    if head_combine not in HEAD_COMBINES:
        raise ValueError(f"head_combine: expected one of {list(HEAD_COMBINES)}, got {head_combine!r}")
    if not isinstance(attention_dropout, (int, float)) or not 0.0 <= attention_dropout < 1.0:
        raise ValueError(f"attention_dropout: expected a probability in [0, 1), got {attention_dropout!r}")
    if not any(logit_inputs):
        raise ValueError(f"{block}: every use_* flag is False; the logit model would get no input")
    if not any(value_inputs):
        raise ValueError(f"{block}: every value_use_* flag is False; the value model would get no input")


def _logits(model: Model, parts: Sequence[Part], rows: int, num_heads: int, what: str) -> Tensor:
    """``[rows, H]`` logits of ``model`` on ``parts``, or a clear error on another shape."""
    logits = call_model(model, parts)
    if tuple(logits.shape) != (rows, num_heads):
        raise GraphValidationError(
            f"logit_model{what}: expected logits of shape [{rows}, {num_heads}] (edges, num_heads), "
            f"got {tuple(logits.shape)}"
        )
    return logits


def _values(model: Model, parts: Sequence[Part], rows: int, num_heads: int, what: str) -> Tensor:
    """``[rows, H, F]`` values of ``model`` on ``parts`` (a ``[rows, H * F]`` output is split per head)."""
    values = call_model(model, parts)
    if values.dim() == 2 and values.shape[0] == rows and values.shape[1] % num_heads == 0:
        return values.view(rows, num_heads, values.shape[1] // num_heads)
    if values.dim() == 3 and values.shape[:2] == (rows, num_heads):
        return values
    raise GraphValidationError(
        f"value_model{what}: expected values of shape [{rows}, {num_heads} * F] or [{rows}, {num_heads}, F] "
        f"(edges, num_heads={num_heads}), got {tuple(values.shape)}"
    )


def attend(weights: Tensor, values: Tensor, receivers: Tensor, num_nodes: int) -> Tensor:
    """``[num_nodes, H, F]``: ``sum_{k: receivers[k] = i} weights[k, h] * values[k, h, :]``.

    ``weights [E, H]``, ``values [E, H, F]``, ``receivers [E]``; a node without in-edges gets 0.
    """
    E, H, F_ = values.shape
    weighted = (weights.unsqueeze(-1) * values).reshape(E, H * F_)
    return aggregate(weighted, receivers, num_nodes, "sum").view(num_nodes, H, F_)


def _combine_heads(attended: Tensor, head_combine: str) -> Tensor:
    """``[N, H, F] -> [N, H * F]`` (``concat``: head ``h`` in columns ``h*F .. h*F+F-1``) or ``[N, F]`` (``mean``)."""
    N, H, F_ = attended.shape
    if head_combine == "concat":
        return attended.reshape(N, H * F_)
    return attended.mean(dim=1)


def _edge_parts(graph: GraphsTuple, inputs: _EdgeInputs, block: str, prefix: str) -> list[Part]:
    parts: list[Part] = []
    if inputs.edges:
        parts.append((require_field(graph.edges, block, f"{prefix}use_edges", "edges"), None))
    if inputs.receiver_nodes:
        parts.append((require_field(graph.nodes, block, f"{prefix}use_receiver_nodes", "nodes"), graph.receivers))
    if inputs.sender_nodes:
        parts.append((require_field(graph.nodes, block, f"{prefix}use_sender_nodes", "nodes"), graph.senders))
    if inputs.globals:
        parts.append((require_field(graph.globals, block, f"{prefix}use_globals", "globals"), graph.edge_graph_index()))
    return parts


def _hetero_edge_parts(
    graph: HeteroGraphsTuple, et: EdgeType, inputs: _EdgeInputs, block: str, prefix: str
) -> list[Part]:
    parts: list[Part] = []
    if inputs.edges:
        parts.append((require_field(graph.edges.get(et), block, f"{prefix}use_edges", f"edges[{et}]"), None))
    if inputs.receiver_nodes:
        nodes = require_field(graph.nodes.get(et.dst), block, f"{prefix}use_receiver_nodes", f"nodes[{et.dst!r}]")
        parts.append((nodes, graph.receivers[et]))
    if inputs.sender_nodes:
        nodes = require_field(graph.nodes.get(et.src), block, f"{prefix}use_sender_nodes", f"nodes[{et.src!r}]")
        parts.append((nodes, graph.senders[et]))
    if inputs.globals:
        globals_ = require_field(graph.globals, block, f"{prefix}use_globals", "globals")
        parts.append((globals_, graph.edge_graph_index(et)))
    return parts


# ----------------------------------------------------------------------------- AttentionBlock


class AttentionBlock(nn.Module):
    """Node update ``nodes [N, Fn] -> [N, Fn']`` by multi-head attention over each node's in-edges.

    See the module docstring for the equations.

    Args:
        logit_model: ``[E, width] -> [E, num_heads]`` attention logits, from the parts
            ``[edges, receiver nodes, sender nodes, globals]`` chosen by ``use_*``.
        value_model: ``[E, width] -> [E, num_heads * F]`` (head ``h`` in columns ``h*F .. h*F+F-1``)
            or ``[E, num_heads, F]``, the values, from the parts chosen by ``value_use_*``.
        node_model: optional ``[N, width] -> [N, Fn']`` on ``[nodes, attended, globals]`` (parts
            chosen by ``node_use_nodes`` / ``node_use_globals``; ``attended`` is always in);
            ``None``: the new node features are the attended values.
        num_heads: ``H``.
        head_combine: ``"concat"`` (attended ``[N, H * F]``) or ``"mean"`` over heads (``[N, F]``).
        use_edges, use_receiver_nodes, use_sender_nodes, use_globals: inputs of ``logit_model``.
        value_use_edges, value_use_receiver_nodes, value_use_sender_nodes, value_use_globals:
            inputs of ``value_model`` (default: the sender nodes only, as in GAT and transformers).
        node_use_nodes, node_use_globals: inputs of ``node_model`` besides the attended values.
        attention_dropout: dropout probability on the attention weights in training mode (GAT).

    ``forward(graph) -> graph.replace(nodes=...)`` (edges and globals pass through).
    :meth:`attention_weights` gives the ``[E, H]`` weights, without dropout.
    """

    def __init__(
        self,
        logit_model: Model,
        value_model: Model,
        node_model: Optional[Model] = None,
        *,
        num_heads: int = 1,
        head_combine: str = "concat",
        use_edges: bool = True,
        use_receiver_nodes: bool = True,
        use_sender_nodes: bool = True,
        use_globals: bool = False,
        value_use_edges: bool = False,
        value_use_receiver_nodes: bool = False,
        value_use_sender_nodes: bool = True,
        value_use_globals: bool = False,
        node_use_nodes: bool = True,
        node_use_globals: bool = False,
        attention_dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.logit_inputs = _EdgeInputs(use_edges, use_receiver_nodes, use_sender_nodes, use_globals)
        self.value_inputs = _EdgeInputs(
            value_use_edges, value_use_receiver_nodes, value_use_sender_nodes, value_use_globals
        )
        _check_options(
            "AttentionBlock", num_heads, head_combine, attention_dropout, self.logit_inputs, self.value_inputs
        )
        self.logit_model = logit_model
        self.value_model = value_model
        self.node_model = node_model
        self.num_heads = num_heads
        self.head_combine = head_combine
        self.node_use_nodes = node_use_nodes
        self.node_use_globals = node_use_globals
        self.attention_dropout = float(attention_dropout)

    def edge_logits(self, graph: GraphsTuple) -> Tensor:
        """``[E, H]``: the logit model on each edge."""
        parts = _edge_parts(graph, self.logit_inputs, "AttentionBlock", "")
        return _logits(self.logit_model, parts, graph.num_edges, self.num_heads, "")

    def attention_weights(self, graph: GraphsTuple) -> Tensor:
        """``[E, H]``: the softmax of the logits over each receiver's in-edges (sums to 1 per head)."""
        return segment_softmax(self.edge_logits(graph), graph.receivers, graph.num_nodes)

    def attended(self, graph: GraphsTuple) -> Tensor:
        """``[N, H * F]`` (``concat``) or ``[N, F]`` (``mean``): the weighted sum of each node's in-edge values."""
        weights = F.dropout(self.attention_weights(graph), self.attention_dropout, self.training)
        parts = _edge_parts(graph, self.value_inputs, "AttentionBlock", "value_")
        values = _values(self.value_model, parts, graph.num_edges, self.num_heads, "")
        return _combine_heads(attend(weights, values, graph.receivers, graph.num_nodes), self.head_combine)

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        attended = self.attended(graph)
        if self.node_model is None:
            return graph.replace(nodes=attended)
        parts: list[Part] = []
        if self.node_use_nodes:
            parts.append((require_field(graph.nodes, "AttentionBlock", "node_use_nodes", "nodes"), None))
        parts.append((attended, None))
        if self.node_use_globals:
            globals_ = require_field(graph.globals, "AttentionBlock", "node_use_globals", "globals")
            parts.append((globals_, graph.node_graph_index()))
        return graph.replace(nodes=call_model(self.node_model, parts))


# ----------------------------------------------------------------------------- GAT


class GATLogits(nn.Module):
    """GAT attention logits ``[E, H]`` from projected receiver and sender nodes (a logit model).

    ``version=1`` (GAT): ``a_k = LeakyReLU(a_dst^h . z_{r_k}^h + a_src^h . z_{s_k}^h)`` on node
    features ``z [N, H * F]``. ``version=2`` (GATv2): ``a_k = a^h . LeakyReLU(t_{r_k}^h + z_{s_k}^h)``
    on node features ``[z | t]`` (``[N, 2 * H * F]``: the source projection ``z`` then the target
    projection ``t``). ``forward_parts([(nodes, receivers), (nodes, senders)])``; v1 scores the
    ``N`` nodes before gathering, as PyG's ``GATConv``.
    """

    def __init__(self, num_heads: int, head_size: int, version: int = 1, negative_slope: float = 0.2) -> None:
        super().__init__()
        if version not in (1, 2):
            raise ValueError(f"version: expected 1 (GAT) or 2 (GATv2), got {version!r}")
        self.num_heads, self.head_size, self.version = num_heads, head_size, version
        self.negative_slope = negative_slope
        if version == 1:
            self.att_dst = nn.Parameter(torch.empty(num_heads, head_size))
            self.att_src = nn.Parameter(torch.empty(num_heads, head_size))
        else:
            self.att = nn.Parameter(torch.empty(num_heads, head_size))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for p in self.parameters():
            nn.init.xavier_uniform_(p)

    def _heads(self, x: Tensor) -> Tensor:
        return x.reshape(x.shape[0], self.num_heads, self.head_size)

    def forward_parts(self, parts: Sequence[Part]) -> Tensor:
        if len(parts) != 2:
            raise ValueError(f"GATLogits: expected the parts [receiver nodes, sender nodes], got {len(parts)} parts")
        (dst_nodes, dst_index), (src_nodes, src_index) = parts
        HF = self.num_heads * self.head_size
        if self.version == 1:
            dst = (self._heads(dst_nodes) * self.att_dst).sum(-1)  # [N, H], scored per node
            src = (self._heads(src_nodes) * self.att_src).sum(-1)
            logits = gather_part((dst, dst_index)) + gather_part((src, src_index))  # [E, H]
            return F.leaky_relu(logits, self.negative_slope)
        hidden = gather_part((dst_nodes[:, HF:], dst_index)) + gather_part((src_nodes[:, :HF], src_index))  # t_r + z_s
        return (self._heads(F.leaky_relu(hidden, self.negative_slope)) * self.att).sum(-1)

    def forward(self, x: Tensor) -> Tensor:
        """On the concatenation ``[receiver nodes, sender nodes]`` (equal halves)."""
        half = x.shape[-1] // 2
        return self.forward_parts([(x[:, :half], None), (x[:, half:], None)])


class _LeadingColumns(nn.Module):
    """A value model: the first ``width`` columns of its single part (sliced before the gather)."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.width = width

    def forward_parts(self, parts: Sequence[Part]) -> Tensor:
        ((values, index),) = parts
        return gather_part((values[:, : self.width], index))

    def forward(self, x: Tensor) -> Tensor:
        return x[:, : self.width]


def _self_loop_skeleton(graph: GraphsTuple) -> tuple[GraphsTuple, Tensor]:
    """``graph``'s structure with one self loop per node appended to its own graph's edges (no features).

    Returns the skeleton and ``order [E + N]``: its row ``j`` is row ``order[j]`` of the edges
    followed by the loops (``[graph edges; loop of node 0, 1, ...]``).
    """
    N = graph.num_nodes
    loops = torch.arange(N, device=graph.device)
    graph_of = torch.cat([graph.edge_graph_index(), graph.node_graph_index()])
    order = torch.argsort(graph_of, stable=True)  # keep every edge inside its graph's block of rows
    skeleton = GraphsTuple(
        nodes=None,
        edges=None,
        globals=None,
        senders=torch.cat([graph.senders, loops]).index_select(0, order),
        receivers=torch.cat([graph.receivers, loops]).index_select(0, order),
        n_node=graph.n_node,
        n_edge=graph.n_edge + graph.n_node,
    )
    return skeleton, order


class GAT(nn.Module):
    """Graph attention layer (GAT, Velickovic et al. 2018; ``version=2``: GATv2, Brody et al. 2022).

    ``forward(graph) -> graph.replace(nodes=[N, H * out_size])`` (``concat``) or ``[N, out_size]``
    (``mean``); reads ``graph.nodes [N, in_size]`` only (edges and globals pass through). With
    ``N(i)`` the senders of ``i``'s in-edges (plus ``i`` itself when ``add_self_loops``):

    - GAT: ``z = W h``; ``e_ij = LeakyReLU(a_dst^h . z_i^h + a_src^h . z_j^h)`` (the paper's
      ``a^T [W h_i || W h_j]``); ``alpha_ij = softmax_{j in N(i)}(e_ij)``;
      ``h'_i = ||_h sum_j alpha_ij^h z_j^h + b`` (or the mean over heads).
    - GATv2: ``z = W_s h``, ``t = W_t h`` (the two halves of the paper's ``W [h_i || h_j]``);
      ``e_ij = a^h . LeakyReLU(t_i^h + z_j^h)``; the same softmax and sum of ``z_j``.

    Built from :class:`AttentionBlock`: the node projection runs once on the ``N`` rows, then
    ``AttentionBlock(GATLogits(...), <sender rows of z>, use_edges=False)``. The layout equals
    PyG's ``GATConv`` / ``GATv2Conv`` (``share_weights=False``, ``bias=False`` on the projections):
    ``tests/test_attention.py`` checks both outputs against PyG with copied weights. No activation
    is applied (the paper puts an ELU between layers).

    Args:
        out_size: features per head ``F``.
        num_heads: ``H``.
        in_size: input width; ``None`` infers it at the first call (lazy).
        version: ``1`` (GAT) or ``2`` (GATv2, more expressive: the ranking of neighbours may depend on
            the receiver).
        head_combine: ``"concat"`` or ``"mean"``.
        negative_slope: of the LeakyReLU (0.2 in both papers).
        add_self_loops: let each node attend to itself too, as the papers and PyG do. A loop is added
            for every node, besides any self loop the graph already has (PyG first removes those).
        bias: add a learned ``b`` to the output.
        attention_dropout: dropout on the attention weights in training mode (0.6 in the paper).
    """

    def __init__(
        self,
        out_size: int,
        num_heads: int = 1,
        in_size: Optional[int] = None,
        *,
        version: int = 1,
        head_combine: str = "concat",
        negative_slope: float = 0.2,
        add_self_loops: bool = True,
        bias: bool = True,
        attention_dropout: float = 0.0,
    ) -> None:
        super().__init__()
        for name, value in (("out_size", out_size), ("num_heads", num_heads)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected a positive int, got {value!r}")
        width = num_heads * out_size
        self.attention = AttentionBlock(
            GATLogits(num_heads, out_size, version, negative_slope),
            _LeadingColumns(width),
            num_heads=num_heads,
            head_combine=head_combine,
            use_edges=False,
            use_receiver_nodes=True,
            use_sender_nodes=True,
            attention_dropout=attention_dropout,
        )
        projected = width * version  # [z] for GAT, [z | t] for GATv2
        self.project = (
            nn.LazyLinear(projected, bias=False) if in_size is None else nn.Linear(in_size, projected, bias=False)
        )
        out_width = width if head_combine == "concat" else out_size
        self.bias = nn.Parameter(torch.zeros(out_width)) if bias else None
        self.add_self_loops = add_self_loops

    @property
    def logits(self) -> GATLogits:
        logits = self.attention.logit_model
        assert isinstance(logits, GATLogits)  # built so in __init__
        return logits

    def _attention_graph(self, graph: GraphsTuple) -> GraphsTuple:
        if graph.nodes is None:
            raise GraphValidationError("nodes: GAT needs graph.nodes, got None")
        in_size = getattr(self.project, "in_features", 0)
        if in_size and graph.nodes.shape[1] != in_size:
            raise GraphValidationError(
                f"nodes: GAT expected {in_size} features per node (in_size), got {graph.nodes.shape[1]}"
            )
        nodes = self.project(graph.nodes)
        if not self.add_self_loops:
            return graph.replace(nodes=nodes, edges=None, globals=None)
        skeleton, _ = graph.cached("attention.gat_self_loops", lambda: _self_loop_skeleton(graph))
        return skeleton.replace(nodes=nodes)

    def attention_weights(self, graph: GraphsTuple) -> Tensor:
        """``[E, H]``, or with ``add_self_loops`` ``[E + N, H]``: the weights of the graph's edges,
        then of each node's self loop (row ``E + i``: node ``i`` attending to itself)."""
        weights = self.attention.attention_weights(self._attention_graph(graph))
        if not self.add_self_loops:
            return weights
        _, order = graph.cached("attention.gat_self_loops", lambda: _self_loop_skeleton(graph))
        return torch.empty_like(weights).index_copy_(0, order, weights)

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        out = self.attention(self._attention_graph(graph)).nodes
        return graph.replace(nodes=out if self.bias is None else out + self.bias)


# ----------------------------------------------------------------------------- HeteroAttentionBlock


class HeteroAttentionBlock(nn.Module):
    """Node update per node type by attention over its in-edges of every edge type arriving at it.

    Per edge type ``r``: logits ``a^r [E_r, H]`` and values ``m^r [E_r, H, F_t]`` from the models of
    ``r`` (inputs ``[edges[r], nodes[r.dst][receivers], nodes[r.src][senders], globals]``). For a
    node ``i`` of type ``t`` the weights are **one softmax over the union** of its in-edges of all
    edge types ``r`` with ``r.dst == t``:
    ``alpha_k = exp(a_k) / sum_{r: r.dst = t} sum_{q in r: r_q = i} exp(a_q)``, then
    ``att_i = sum_k alpha_k m_k`` and ``v'_i = phi_v^t([v_i, att_i, u])`` (or ``att_i``).

    Why one softmax over the union and not one per edge type combined afterwards: attention ranks
    a node's neighbours against each other, and neighbours of different types are neighbours all
    the same. With the union the weights of a node's whole neighbourhood sum to 1, edge types
    compete (a node can learn to ignore a type), and a type with a single edge does not get weight
    1 merely for being alone; per-type softmaxes would give each type weight 1 however relevant it
    is (as HGT, and unlike a per-relation ``GATConv`` inside PyG's ``HeteroConv``). On a graph of
    one node type and one edge type it is exactly :class:`AttentionBlock` (tested). The cost: all
    edge types arriving at a node type must give values of the same width ``H * F_t``.

    Args:
        logit_models, value_models: a model per edge type (``{EdgeType | (src, dst): model}``, the
            same keys); edge types without models take no part.
        node_models: optional ``{node_type: model}`` on ``[nodes[t], attended, globals]``; a node
            type with a model and no arriving edge type gets ``[nodes[t], globals]``. Node types
            without a model and with arriving edge types become the attended values; the others
            pass through unchanged.
        num_heads, head_combine, use_*, value_use_*, node_use_*, attention_dropout: as in
            :class:`AttentionBlock`.
    """

    def __init__(
        self,
        logit_models: EdgeTypeMapping[Model],
        value_models: EdgeTypeMapping[Model],
        node_models: Optional[Mapping[str, Model]] = None,
        *,
        num_heads: int = 1,
        head_combine: str = "concat",
        use_edges: bool = True,
        use_receiver_nodes: bool = True,
        use_sender_nodes: bool = True,
        use_globals: bool = False,
        value_use_edges: bool = False,
        value_use_receiver_nodes: bool = False,
        value_use_sender_nodes: bool = True,
        value_use_globals: bool = False,
        node_use_nodes: bool = True,
        node_use_globals: bool = False,
        attention_dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.logit_inputs = _EdgeInputs(use_edges, use_receiver_nodes, use_sender_nodes, use_globals)
        self.value_inputs = _EdgeInputs(
            value_use_edges, value_use_receiver_nodes, value_use_sender_nodes, value_use_globals
        )
        _check_options(
            "HeteroAttentionBlock", num_heads, head_combine, attention_dropout, self.logit_inputs, self.value_inputs
        )
        self.logit_models, self._keys = _edge_models(logit_models)
        self.value_models, value_keys = _edge_models(value_models)
        if set(self._keys) != set(value_keys):
            raise ValueError(
                f"value_models: expected the edge types of logit_models {sorted(map(str, self._keys))}, "
                f"got {sorted(map(str, value_keys))}"
            )
        self.node_models = _node_models(node_models or {})
        self.num_heads = num_heads
        self.head_combine = head_combine
        self.node_use_nodes = node_use_nodes
        self.node_use_globals = node_use_globals
        self.attention_dropout = float(attention_dropout)

    def _edge_types_into(self, node_type: str) -> list[EdgeType]:
        return [et for et in sorted(self._keys) if et.dst == node_type]

    def _check_types(self, graph: HeteroGraphsTuple) -> None:
        for et in self._keys:
            if et not in graph.n_edge:
                raise GraphValidationError(
                    f"edge type {et}: HeteroAttentionBlock has models for it but the graph has edge types "
                    f"{[str(e) for e in graph.edge_types]}"
                )
        for t in self.node_models:
            if t not in graph.n_node:
                raise GraphValidationError(
                    f"node type {t!r}: HeteroAttentionBlock has a node model for it but the graph has node types "
                    f"{list(graph.node_types)}"
                )

    def edge_logits(self, graph: HeteroGraphsTuple, edge_type: EdgeTypeLike) -> Tensor:
        """``[E_r, H]``: the logit model of ``edge_type`` on its edges."""
        et = EdgeType.coerce(edge_type)
        parts = _hetero_edge_parts(graph, et, self.logit_inputs, "HeteroAttentionBlock", "")
        return _logits(self.logit_models[self._keys[et]], parts, graph.num_edges[et], self.num_heads, f"[{et}]")

    def attention_weights(self, graph: HeteroGraphsTuple) -> dict[EdgeType, Tensor]:
        """``{edge_type: [E_r, H]}``: the weights; per receiving node they sum to 1 across edge types."""
        self._check_types(graph)
        weights: dict[EdgeType, Tensor] = {}
        for t in sorted({et.dst for et in self._keys}):
            incoming = self._edge_types_into(t)
            joint = self._joint_weights(graph, t, incoming)
            weights.update(zip(incoming, joint.split([graph.num_edges[et] for et in incoming])))
        return weights

    def _joint_weights(self, graph: HeteroGraphsTuple, node_type: str, incoming: list[EdgeType]) -> Tensor:
        """``[sum_r E_r, H]``: one softmax over the in-edges of all ``incoming`` types, rows in that order."""
        logits = torch.cat([self.edge_logits(graph, et) for et in incoming])
        receivers = torch.cat([graph.receivers[et] for et in incoming])
        return segment_softmax(logits, receivers, graph.num_nodes[node_type])

    def _attended(self, graph: HeteroGraphsTuple, node_type: str, incoming: list[EdgeType]) -> Tensor:
        weights = F.dropout(self._joint_weights(graph, node_type, incoming), self.attention_dropout, self.training)
        values = []
        for et in incoming:
            parts = _hetero_edge_parts(graph, et, self.value_inputs, "HeteroAttentionBlock", "value_")
            values.append(
                _values(self.value_models[self._keys[et]], parts, graph.num_edges[et], self.num_heads, f"[{et}]")
            )
        widths = {v.shape[-1] for v in values}
        if len(widths) != 1:
            found = ", ".join(f"{et}: {self.num_heads} x {v.shape[-1]}" for et, v in zip(incoming, values))
            raise GraphValidationError(
                f"value_models: the edge types into node type {node_type!r} give values of different widths "
                f"({found}); one softmax over their union needs one width per receiving node type"
            )
        receivers = torch.cat([graph.receivers[et] for et in incoming])
        attended = attend(weights, torch.cat(values), receivers, graph.num_nodes[node_type])
        return _combine_heads(attended, self.head_combine)

    def forward(self, graph: HeteroGraphsTuple) -> HeteroGraphsTuple:
        self._check_types(graph)
        nodes = dict(graph.nodes)
        name = "HeteroAttentionBlock"
        for t in sorted({et.dst for et in self._keys} | set(self.node_models)):
            incoming = self._edge_types_into(t)
            attended = self._attended(graph, t, incoming) if incoming else None
            if t not in self.node_models:
                nodes[t] = attended
                continue
            parts: list[Part] = []
            if self.node_use_nodes:
                parts.append((require_field(graph.nodes.get(t), name, "node_use_nodes", f"nodes[{t!r}]"), None))
            if attended is not None:
                parts.append((attended, None))
            if self.node_use_globals:
                globals_ = require_field(graph.globals, name, "node_use_globals", "globals")
                parts.append((globals_, graph.node_graph_index(t)))
            if not parts:
                raise GraphValidationError(
                    f"nodes[{t!r}]: HeteroAttentionBlock got no input for this node type (no edge type with models "
                    "arrives and node_use_nodes/node_use_globals are False)"
                )
            nodes[t] = call_model(self.node_models[t], parts)
        return graph.replace(nodes=nodes)


# ----------------------------------------------------------------------------- SelfAttention


def _per_head(name: str, x: Tensor, rows: int) -> Tensor:
    """``[N, H, D]`` from ``[N, H, D]``, or ``[N, D]`` as one head."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a tensor [num_nodes, num_heads, size], got {type(x).__name__}")
    if x.dim() == 2:
        x = x.unsqueeze(1)
    if x.dim() != 3 or x.shape[0] != rows:
        raise GraphValidationError(
            f"{name}: expected shape [{rows}, num_heads, size] or [{rows}, size] (one row per node of "
            f"attention_graph), got {tuple(x.shape)}"
        )
    return x


class SelfAttention(nn.Module):
    """Multi-head self-attention along the edges of a graph (graph_nets' ``modules.SelfAttention``).

    Every node attends to the senders of its in-edges: with per-node queries ``q``, keys ``k`` and
    values ``v`` (``H`` heads), for each edge ``s -> r`` and head ``h``
    ``a_k^h = q_r^h . k_s^h`` (divided by ``sqrt(key_size)`` when ``scale``), the weights are the
    softmax of ``a`` over each receiver's in-edges, and ``out_r^h = sum_k alpha_k^h v_s^h``.
    A node without in-edges gets 0. graph_nets does not scale (``scale=False``, the default);
    ``scale=True`` is the transformer's scaled dot product.

    ``forward(node_values [N, H, V], node_keys [N, H, K], node_queries [N, H, K], attention_graph)``
    returns ``attention_graph.replace(nodes=[N, H * V])``: head ``h`` in columns ``h*V .. h*V+V-1``
    (graph_nets returns ``[N, H, V]``; graphblocks containers hold 2-d features). ``[N, D]``
    inputs count as one head. Only ``senders``, ``receivers`` and the counts of
    ``attention_graph`` are read: node ``A`` attends to node ``B`` iff there is an edge ``B -> A``.
    """

    def __init__(self, scale: bool = False) -> None:
        super().__init__()
        self.scale = scale

    def attention_weights(self, node_keys: Tensor, node_queries: Tensor, attention_graph: GraphsTuple) -> Tensor:
        """``[E, H]``: the softmax of ``q_r . k_s`` over each receiver's in-edges."""
        N = attention_graph.num_nodes
        keys, queries = _per_head("node_keys", node_keys, N), _per_head("node_queries", node_queries, N)
        if keys.shape[1:] != queries.shape[1:]:
            raise GraphValidationError(
                f"node_queries: expected [num_heads, size] {list(keys.shape[1:])} as node_keys, "
                f"got {list(queries.shape[1:])}"
            )
        logits = (
            keys.index_select(0, attention_graph.senders) * queries.index_select(0, attention_graph.receivers)
        ).sum(-1)
        if self.scale:
            logits = logits / keys.shape[-1] ** 0.5
        return segment_softmax(logits, attention_graph.receivers, N)

    def forward(
        self, node_values: Tensor, node_keys: Tensor, node_queries: Tensor, attention_graph: GraphsTuple
    ) -> GraphsTuple:
        N = attention_graph.num_nodes
        values = _per_head("node_values", node_values, N)
        weights = self.attention_weights(node_keys, node_queries, attention_graph)
        if values.shape[1] != weights.shape[1]:
            raise GraphValidationError(
                f"node_values: expected {weights.shape[1]} heads (as node_keys), got {values.shape[1]}"
            )
        attended = attend(weights, values.index_select(0, attention_graph.senders), attention_graph.receivers, N)
        return attention_graph.replace(nodes=attended.reshape(N, attended.shape[1] * attended.shape[2]))


# ----------------------------------------------------------------------------- a learned reducer


class AttentionReducer(nn.Module):
    """A learned softmax-weighted sum, usable wherever blocks take a reducer (a ``gb.SegmentReduceFn``).

    ``forward(values [R, F], index [R], num_segments S) -> [S, F]``: row ``r`` of segment ``s`` gets the
    weight ``softmax_{q in s}(w . values[q])[r]``, one logit per row from a linear map ``w [F, 1]`` of the
    row itself (for an edge block's messages, which read receiver and sender, a learned weight
    ``a(v_r, v_s)``: one-head attention whose logits come from the messages). An empty segment gives
    zeros. No bias: the softmax ignores a shift shared by a segment's logits. ``w`` starts at zero, so an
    untrained reducer is the mean (up to float rounding), and building one draws no random numbers (a
    model built under one seed is initialized as with a built-in reducer, apart from ``w``). Each block
    that should learn its own weighting needs its own instance; all rows it reduces are ``F`` wide.
    PyG's counterpart is ``AttentionalAggregation`` with a linear gate.
    """

    def __init__(self, size: int) -> None:
        super().__init__()
        self.logit_weight = nn.Parameter(torch.zeros(size, 1))

    def reset_parameters(self) -> None:
        nn.init.zeros_(self.logit_weight)

    def weights(self, values: Tensor, index: Tensor, num_segments: int) -> Tensor:
        """``[R, 1]``: each row's weight within its segment (they sum to 1 per non-empty segment)."""
        return segment_softmax(values @ self.logit_weight, index, num_segments)

    def forward(self, values: Tensor, index: Tensor, num_segments: int) -> Tensor:
        return aggregate(self.weights(values, index, num_segments) * values, index, num_segments, "sum")
