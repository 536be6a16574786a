"""graph_nets' standard modules and encode-process-decode, as compositions of the blocks.

Each module is a few :class:`~graphblocks.EdgeBlock` / :class:`~graphblocks.NodeBlock` /
:class:`~graphblocks.GlobalBlock` with fixed ``use_*`` flags (the flags graph_nets' ``modules.py``
sets), so it inherits the blocks' shapes, errors, ``forward_parts`` fast path and empty-set rule
(an aggregate over nothing is 0):

======================  ===============================================================  =================
module                  update                                                           returns new
======================  ===============================================================  =================
``InteractionNetwork``  ``e' = phi_e([e, v_r, v_s])``, ``v' = phi_v([v, (+) e'_in])``      edges, nodes
``RelationNetwork``     ``m = phi_e([v_r, v_s])``, ``u' = phi_u((+)_graph m)``             globals
``DeepSets``            ``v' = phi_v([v, u])``, ``u' = phi_u((+)_graph v')``               nodes, globals
``CommNet``             ``m = phi_e(v_s)``, ``v' = phi_v([phi_enc(v), (+) m_in])``         nodes
======================  ===============================================================  =================

``(+)`` is the module's ``reducer`` (default ``"sum"``, graph_nets' default; any reducer the
blocks accept, a name or a callable, is passed through). Differences from graph_nets, common to
all: the constructors take models (modules or callables), not model factories; there are no
per-call ``*_model_kwargs``; reducers are names or ``fn(values, index, num_segments)`` rather
than TensorFlow segment ops.

:class:`EncodeProcessDecode` is the model of graph_nets' demos (encoder, a core applied
``num_processing_steps`` times to the concatenation of the encoded graph and the latest latent
graph, decoder and output transform after every step); :func:`concat_features` is the
feature-axis concatenation it uses (graph_nets' ``utils_tf.concat(graphs, axis=1)``).
"""

from __future__ import annotations

from typing import Optional, Sequence, Union, cast

import torch
from torch import Tensor, nn

from .aggregation import ReducerLike
from .blocks import EdgeBlock, GlobalBlock, Model, NodeBlock
from .graphs import AnyGraph, GraphsTuple, HeteroGraphsTuple
from .mlp import MLP
from .modules import GraphIndependent, GraphNetwork

__all__ = ["CommNet", "DeepSets", "EncodeProcessDecode", "InteractionNetwork", "RelationNetwork", "concat_features"]


# ----------------------------------------------------------------------------- graph_nets' modules


class InteractionNetwork(nn.Module):
    """Interaction network (Battaglia et al. 2016): edge update, then node update, no globals.

    ``e'_k = phi_e([e_k, v_{r_k}, v_{s_k}])``          ``edges [E, Fe] -> [E, Fe']``

    ``v'_i = phi_v([v_i, (+)_{k: r_k = i} e'_k])``     ``nodes [N, Fn] -> [N, Fn']``

    ``globals`` are neither read nor changed (they may be ``None``). As graph_nets'
    ``InteractionNetwork`` (``EdgeBlock(use_globals=False)``, ``NodeBlock(use_sent_edges=False,
    use_globals=False)``).

    Args:
        edge_model: ``phi_e``, ``[E, Fe + 2 Fn] -> [E, Fe']``.
        node_model: ``phi_v``, ``[N, Fn + Fe'] -> [N, Fn']``.
        reducer: ``(+)`` over each node's in-edges (0 for a node without in-edges).
    """

    def __init__(self, edge_model: Model, node_model: Model, reducer: ReducerLike = "sum") -> None:
        super().__init__()
        self.edge_block = EdgeBlock(edge_model, use_globals=False)
        self.node_block = NodeBlock(node_model, use_sent_edges=False, use_globals=False, reducer=reducer)

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        out: GraphsTuple = self.node_block(self.edge_block(graph))
        return out


class RelationNetwork(nn.Module):
    """Relation network (Santoro et al. 2017): a global from every related pair of nodes.

    ``m_k = phi_e([v_{r_k}, v_{s_k}])``       one relation per edge, ``[E, Fm]``

    ``u'_g = phi_u((+)_{k in g} m_k)``         ``globals -> [G, Fg']``

    Returns the input graph with new ``globals`` only: the relations ``m`` are internal, edges and
    nodes pass unchanged (as graph_nets). The input edge features and globals are not read (they
    may be ``None``); a graph without edges gets ``phi_u(0)``. For the paper's all-pairs
    relations, give the graph every ordered pair of its nodes as edges.

    Args:
        edge_model: ``phi_e``, ``[E, 2 Fn] -> [E, Fm]``.
        global_model: ``phi_u``, ``[G, Fm] -> [G, Fg']``.
        reducer: ``(+)`` over each graph's edges.
    """

    def __init__(self, edge_model: Model, global_model: Model, reducer: ReducerLike = "sum") -> None:
        super().__init__()
        self.edge_block = EdgeBlock(edge_model, use_edges=False, use_globals=False)
        self.global_block = GlobalBlock(global_model, use_nodes=False, use_globals=False, reducer=reducer)

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        return graph.replace(globals=self.global_block(self.edge_block(graph)).globals)


class DeepSets(nn.Module):
    """DeepSets (Zaheer et al. 2017): nodes as a set, conditioned on the globals; no edges used.

    ``v'_i = phi_v([v_i, u_{g(i)}])``         ``nodes [N, Fn] -> [N, Fn']``

    ``u'_g = phi_u((+)_{i in g} v'_i)``        ``globals [G, Fg] -> [G, Fg']``

    Needs ``graph.globals``; edges, senders and receivers pass unchanged. Like graph_nets (and
    unlike the paper, which returns only ``u'``) the new nodes are returned too; for the paper's
    model take ``graph.replace(globals=deep_sets(graph).globals)``. A graph without nodes gets
    ``phi_u(0)``.

    Args:
        node_model: ``phi_v``, ``[N, Fn + Fg] -> [N, Fn']``.
        global_model: ``phi_u``, ``[G, Fn'] -> [G, Fg']``.
        reducer: ``(+)`` over each graph's nodes.
    """

    def __init__(self, node_model: Model, global_model: Model, reducer: ReducerLike = "sum") -> None:
        super().__init__()
        self.node_block = NodeBlock(node_model, use_received_edges=False, use_sent_edges=False, use_globals=True)
        self.global_block = GlobalBlock(global_model, use_edges=False, use_globals=False, reducer=reducer)

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        out: GraphsTuple = self.global_block(self.node_block(graph))
        return out


class CommNet(nn.Module):
    """CommNet (Sukhbaatar et al. 2016, in the form of Hoshen 2017, eq. 2): nodes from their senders.

    ``m_k = phi_e(v_{s_k})``                               a message per edge, from its sender

    ``v'_i = phi_v([phi_enc(v_i), (+)_{k: r_k = i} m_k])``  ``nodes [N, Fn] -> [N, Fn']``

    Returns the input graph with new ``nodes`` only: the messages are internal, edges and globals
    pass unchanged and are not read (they may be ``None``). As graph_nets' ``CommNet``; its node
    encoder block there also carries an unused ``reducer``.

    Args:
        edge_model: ``phi_e`` (graph_nets' ``Psi_com``), ``[E, Fn] -> [E, Fm]``.
        node_encoder_model: ``phi_enc`` (``Phi``), ``[N, Fn] -> [N, Fh]``.
        node_model: ``phi_v`` (``Theta``), ``[N, Fh + Fm] -> [N, Fn']``.
        reducer: ``(+)`` over each node's in-edges (0 for a node without in-edges).
    """

    def __init__(
        self, edge_model: Model, node_encoder_model: Model, node_model: Model, reducer: ReducerLike = "sum"
    ) -> None:
        super().__init__()
        self.edge_block = EdgeBlock(edge_model, use_edges=False, use_receiver_nodes=False, use_globals=False)
        self.node_encoder_block = NodeBlock(
            node_encoder_model, use_received_edges=False, use_sent_edges=False, use_globals=False
        )
        self.node_block = NodeBlock(node_model, use_sent_edges=False, use_globals=False, reducer=reducer)

    def forward(self, graph: GraphsTuple) -> GraphsTuple:
        encoded = self.node_encoder_block(self.edge_block(graph))  # nodes: phi_enc(v), edges: m
        return graph.replace(nodes=self.node_block(encoded).nodes)


# ----------------------------------------------------------------------------- encode-process-decode


def _concat_field(name: str, values: Sequence[Optional[Tensor]]) -> Optional[Tensor]:
    present = [v is not None for v in values]
    if not any(present):
        return None
    if not all(present):
        missing = [i for i, p in enumerate(present) if not p]
        raise ValueError(
            f"{name}: concat_features needs the field in every graph or in none; graphs {missing} of "
            f"{len(values)} have None (an encoder without a model for it, or a core that adds it?)"
        )
    rows = {v.shape[0] for v in values}  # type: ignore[union-attr]
    if len(rows) != 1:
        raise ValueError(f"{name}: concat_features needs graphs of the same structure, got rows {sorted(rows)}")
    return values[0] if len(values) == 1 else torch.cat(values, dim=-1)  # type: ignore[arg-type]


def concat_features(graphs: Sequence[AnyGraph]) -> AnyGraph:
    """The graphs' features concatenated along the feature axis: ``[rows, F_1 + F_2 + ...]`` per field.

    All graphs must share their structure (``senders``, ``receivers``, ``n_node``, ``n_edge``,
    and node/edge types for hetero graphs), which is taken from the first; only row counts are
    checked, since comparing the index tensors would cost a device sync per call. A feature field
    (per type for hetero graphs) must be present in every graph or in none. graph_nets:
    ``utils_tf.concat(graphs, axis=1)``.
    """
    graphs = list(graphs)
    if not graphs:
        raise ValueError("graphs: concat_features needs at least one graph")
    first = graphs[0]
    if any(type(g) is not type(first) for g in graphs):
        raise TypeError(f"graphs: expected containers of one kind, got {[type(g).__name__ for g in graphs]}")
    globals_ = _concat_field("globals", [g.globals for g in graphs])
    if isinstance(first, GraphsTuple):
        homogeneous = cast(list[GraphsTuple], graphs)  # all of first's type (checked above)
        return first.replace(
            nodes=_concat_field("nodes", [g.nodes for g in homogeneous]),
            edges=_concat_field("edges", [g.edges for g in homogeneous]),
            globals=globals_,
        )
    hetero = cast(list[HeteroGraphsTuple], graphs)
    for g in hetero[1:]:
        if set(g.node_types) != set(first.node_types) or set(g.edge_types) != set(first.edge_types):
            raise ValueError("graphs: concat_features needs hetero graphs with the same node and edge types")
    nodes = {t: _concat_field(f"nodes[{t!r}]", [g.nodes.get(t) for g in hetero]) for t in first.node_types}
    edges = {et: _concat_field(f"edges[{et}]", [g.edges.get(et) for g in hetero]) for et in first.edge_types}
    return first.replace(
        nodes={t: v for t, v in nodes.items() if v is not None},
        edges={et: v for et, v in edges.items() if v is not None},
        globals=globals_,
    )


def _check_steps(steps: int) -> int:
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"num_processing_steps: expected an int >= 1, got {steps!r}")
    return steps


class EncodeProcessDecode(nn.Module):
    """Encode, process ``T`` times, decode after every step: the model of graph_nets' demos.

    ``h_0 = encoder(graph)``

    ``h_t = core(concat_features([h_0, h_{t-1}]))``          ``t = 1 .. T``

    ``out_t = output_transform(decoder(h_t))``

    so the core always sees the encoded input next to its latest state (its input widths are
    ``[F_enc + F_core]`` per field, with ``F_core = F_enc`` since ``h_0`` takes the place of
    ``h_{t-1}`` at the first step). ``forward(graph)`` returns ``[out_1, ..., out_T]`` (the
    demos put a loss on every step) or, with ``return_all=False``, ``out_T`` alone (the decoder
    then runs only once). Works on ``GraphsTuple`` and ``HeteroGraphsTuple`` (with hetero
    encoder, core and decoder).

    Args:
        encoder, core, decoder: modules ``graph -> graph``, for example ``GraphIndependent``,
            ``GraphNetwork`` (or any module above), ``GraphIndependent``.
        output_transform: ``graph -> graph`` after the decoder (graph_nets: a linear layer per
            field to the output widths), or ``None``.
        num_processing_steps: ``T >= 1``; ``forward(graph, num_processing_steps=...)`` overrides it
            (for example more steps at test time, as the shortest-path demo does).
        return_all: return every step's output (default) or only the last.

    Differences from graph_nets' demo class: the parts are passed in (see :meth:`from_mlps` for the
    demo's own MLP parts), ``num_processing_steps`` has a default, and ``return_all`` exists.
    """

    def __init__(
        self,
        encoder: nn.Module,
        core: nn.Module,
        decoder: nn.Module,
        output_transform: Optional[nn.Module] = None,
        num_processing_steps: int = 1,
        return_all: bool = True,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.core = core
        self.decoder = decoder
        self.output_transform = output_transform
        self.num_processing_steps = _check_steps(num_processing_steps)
        self.return_all = return_all

    @classmethod
    def from_mlps(
        cls,
        edge_output_size: Optional[int] = None,
        node_output_size: Optional[int] = None,
        global_output_size: Optional[int] = None,
        latent_size: int = 16,
        num_layers: int = 2,
        use_globals: bool = True,
        reducer: ReducerLike = "sum",
        num_processing_steps: int = 1,
        return_all: bool = True,
    ) -> EncodeProcessDecode:
        """graph_nets' demo model: every model an ``MLP([latent_size] * num_layers)`` with the
        activation after its last layer and ``LayerNorm`` on its output, encoder and decoder
        ``GraphIndependent``, core a full ``GraphNetwork``, output transform one linear layer per
        field whose ``*_output_size`` is given (a field without one is returned at the latent
        width). ``use_globals=False`` drops every global model, for graphs without globals. The
        MLPs are lazy: run one forward pass before building the optimizer.
        """

        def mlp() -> MLP:
            return MLP([latent_size] * num_layers, latent_size, activate_final=True, layer_norm=True)

        def linear(size: Optional[int]) -> Optional[nn.Module]:
            return None if size is None else nn.LazyLinear(size)

        def independent() -> GraphIndependent:
            return GraphIndependent(mlp(), mlp(), mlp() if use_globals else None)

        if not use_globals and global_output_size is not None:
            raise ValueError("global_output_size: needs use_globals=True (the model has no global model)")
        core = GraphNetwork(mlp(), mlp(), mlp() if use_globals else None, reducer=reducer, use_globals=use_globals)
        output = GraphIndependent(linear(edge_output_size), linear(node_output_size), linear(global_output_size))
        return cls(independent(), core, independent(), output, num_processing_steps, return_all)

    def _decode(self, latent: AnyGraph) -> AnyGraph:
        decoded: AnyGraph = self.decoder(latent)
        return decoded if self.output_transform is None else self.output_transform(decoded)

    def forward(self, graph: AnyGraph, num_processing_steps: Optional[int] = None) -> Union[list[AnyGraph], AnyGraph]:
        steps = self.num_processing_steps if num_processing_steps is None else _check_steps(num_processing_steps)
        encoded = self.encoder(graph)
        latent = encoded
        outputs = []
        for step in range(steps):
            latent = self.core(concat_features([encoded, latent]))
            if self.return_all or step == steps - 1:
                outputs.append(self._decode(latent))
        return outputs if self.return_all else outputs[-1]
