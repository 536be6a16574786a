"""GNN actor-critic for swarms (thesis chapter 4), built from graphblocks blocks.

Data flow of one trunk (actor and critic each have one unless ``share_gnn``)::

    observation graph --encoder--> latent graph --hop 1--> ... --hop K--> latent agent nodes
    encoder: GraphIndependent of linear layers (nodes, edges, globals -> latent_size),
             HeteroGraphIndependent for heterogeneous graphs (one linear layer per node/edge type)
    hop:     GraphNetwork (HeteroGraphNetwork): edge MLP then node MLP (then global MLP when the
             graph has globals), each one hidden layer of latent_size with tanh, in a Stack with
             residual connections; num_hops = 0 keeps only the encoded node features (debug mode).
             The last hop updates only what the heads read (agent nodes; no globals).

Heads, on the latent of each agent node (node type ``agent_type`` in heterogeneous graphs):

- actor:  MLP(actor_hidden_sizes, tanh) whose last linear layer gives the mean ``mu [A, 2]`` of a
  diagonal Gaussian; ``log_std [2]`` is a learnable, state-independent parameter (init 0).
- critic: MLP(critic_hidden_sizes, tanh) -> one value per agent node ``[A]``; with
  ``value_mode = mean | min | max`` these are aggregated over the agents of each world
  (``graphblocks.aggregate``) to one value per world ``[G]``.

Everything is built with explicit input sizes read from an example observation (no lazy
modules), on the CPU (move the policy with ``.to(device)``), and initialized orthogonally: hidden
layers gain sqrt(2), policy output 0.01, value output 1.0, biases 0. The weights do not depend on
the number of agents, so a policy trained on N agents runs on M. ``compile = true`` wraps both
trunks in ``torch.compile`` (``nn.Module.compile``: parameter names and checkpoints unchanged).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Optional, Union

import torch
from torch import Tensor, nn

from graphblocks import (
    MLP,
    AnyGraph,
    GraphIndependent,
    GraphNetwork,
    GraphsTuple,
    HeteroGraphIndependent,
    HeteroGraphNetwork,
    HeteroGraphsTuple,
    Stack,
    aggregate,
    segment_softmax,
)

from .config import PolicyConfig

__all__ = ["AttentionReducer", "GNNActorCritic", "GraphTrunk", "gaussian_entropy", "gaussian_log_prob"]


LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def gaussian_log_prob(action: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """Log density of a diagonal Gaussian, summed over the action dimensions: ``[A, D] -> [A]``."""
    z = (action - mean) * torch.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - LOG_SQRT_2PI).sum(-1)


def gaussian_entropy(log_std: Tensor, rows: Union[int, torch.Size]) -> Tensor:
    """Entropy of the diagonal Gaussian (independent of the mean): ``log_std [..., D]`` -> ``[rows]``
    (``rows``: an int, or the batch shape ``[...]`` of a per-sample ``log_std``)."""
    shape = torch.Size([rows]) if isinstance(rows, int) else rows
    return (0.5 + LOG_SQRT_2PI + log_std).sum(-1).expand(shape)


def _linear(in_size: int, out_size: int) -> nn.Linear:
    return nn.Linear(in_size, out_size)


def _hop_mlp(in_size: int, latent: int) -> MLP:
    """Edge/node/global model of one hop: one hidden layer of ``latent``, tanh."""
    return MLP([latent], latent, in_size=in_size, activation="tanh")


class AttentionReducer(nn.Module):
    """Learned attention aggregation (``policy.reducer = "attention"``): a softmax-weighted sum.

    ``forward(values [R, F], index [R], num_segments S) -> [S, F]``: row ``r`` of segment ``s`` gets
    the weight ``softmax_{q in s}(w . values[q])[r]``, one logit per row from a linear map of the
    row itself (for a hop's messages, the edge MLP's output, which reads the receiver and the sender:
    a learnable weight ``a(x_i, x_j)`` as in the thesis' attentional GNNs, one head). An empty
    segment gives zeros. No bias: the softmax ignores a shift shared by a segment's logits. ``w``
    starts at zero (:meth:`reset_parameters`), so an untrained hop aggregates like ``mean`` (up to
    float rounding). A graphblocks callable reducer (``gb.SegmentReduceFn``).
    """

    def __init__(self, size: int) -> None:
        super().__init__()
        # a plain parameter, not an nn.Linear: it draws no random numbers, so under one seed the rest
        # of the policy is initialized exactly as with a built-in reducer
        self.logit_weight = nn.Parameter(torch.zeros(size, 1, device="cpu"))

    def reset_parameters(self) -> None:
        nn.init.zeros_(self.logit_weight)

    def weights(self, values: Tensor, index: Tensor, num_segments: int) -> Tensor:
        """``[R, 1]``: each row's weight within its segment (they sum to 1 per non-empty segment)."""
        return segment_softmax(values @ self.logit_weight, index, num_segments)

    def forward(self, values: Tensor, index: Tensor, num_segments: int) -> Tensor:
        return aggregate(self.weights(values, index, num_segments) * values, index, num_segments, "sum")


def _hop_reducer(config: PolicyConfig) -> Union[str, AttentionReducer]:
    """The aggregation of one hop: a built-in name, or a fresh :class:`AttentionReducer` (its own
    logit layer per hop, used by every aggregation of that hop: all rows are ``latent_size`` wide)."""
    return AttentionReducer(config.latent_size) if config.reducer == "attention" else config.reducer


def _feature_width(x: Optional[Tensor], what: str) -> int:
    if x is None:
        raise ValueError(f"{what}: the policy needs features here (got None)")
    return x.shape[-1]


class GraphTrunk(nn.Module):
    """Encoder + ``Stack`` of ``num_hops`` message-passing hops; returns the latent graph."""

    def __init__(self, example: AnyGraph, config: PolicyConfig, agent_type: Optional[str] = None) -> None:
        super().__init__()
        L = config.latent_size
        hops = config.num_hops
        self.hetero = isinstance(example, HeteroGraphsTuple)
        has_globals = example.globals is not None
        global_encoder = _linear(example.globals.shape[-1], L) if example.globals is not None and hops > 0 else None
        g_in = L if has_globals else 0  # width of the globals part of a block input

        self.encoder: nn.Module
        if isinstance(example, GraphsTuple):
            self.encoder = GraphIndependent(
                edge_model=_linear(_feature_width(example.edges, "edges"), L) if hops > 0 else None,
                node_model=_linear(_feature_width(example.nodes, "nodes"), L),
                global_model=global_encoder,
            )

            def make_hop(last: bool) -> nn.Module:
                return GraphNetwork(
                    edge_model=_hop_mlp(3 * L + g_in, L),  # [edge, receiver node, sender node, (globals)]
                    node_model=_hop_mlp(2 * L + g_in, L),  # [node, aggregated in-edges, (globals)]
                    global_model=_hop_mlp(2 * L + g_in, L) if has_globals and not last else None,
                    reducer=_hop_reducer(config),
                    use_globals=has_globals,
                )
        else:
            node_types = list(example.node_types)
            edge_types = list(example.edge_types)
            self.encoder = HeteroGraphIndependent(
                edge_models={et: _linear(_feature_width(example.edges.get(et), f"edges[{et}]"), L) for et in edge_types}
                if hops > 0
                else {},
                node_models={
                    t: _linear(_feature_width(example.nodes.get(t), f"nodes[{t!r}]"), L)
                    for t in (node_types if hops > 0 or agent_type is None else [agent_type])
                },
                global_model=global_encoder,
            )
            concat = config.type_combine == "concat"

            def received_width(t: str) -> int:
                k = sum(1 for et in edge_types if et.dst == t)
                return k * L if concat else (L if k else 0)

            def global_in() -> int:
                n_t, n_e = len(node_types), len(edge_types)
                return ((n_t + n_e) * L if concat else 2 * L) + g_in

            def make_hop(last: bool) -> nn.Module:
                # The last hop only updates what the heads read: the agent nodes (other node
                # types pass through), and no globals.
                updated = [agent_type] if last and agent_type is not None else node_types
                return HeteroGraphNetwork(
                    edge_models={et: _hop_mlp(3 * L + g_in, L) for et in edge_types},
                    node_models={t: _hop_mlp(L + received_width(t) + g_in, L) for t in updated},
                    global_model=_hop_mlp(global_in(), L) if has_globals and not last else None,
                    reducer=_hop_reducer(config),
                    type_combine=config.type_combine,
                    use_globals=has_globals,
                )

        self.gnn = Stack([make_hop(last=i == hops - 1) for i in range(hops)], residual=config.residual)

    def forward(
        self, graph: AnyGraph, nodes_only: bool = False
    ) -> Union[AnyGraph, Tensor, Mapping[str, Optional[Tensor]], None]:
        """The latent graph; with ``nodes_only`` its node features only (``[N, L]``, a dict per node type
        if heterogeneous), the last hop computing just what they need (``Stack.forward_nodes``: its edge
        MLP's last layer after the aggregation, on the node rows): what the heads read."""
        latent = self.encoder(graph)
        return self.gnn.forward_nodes(latent) if nodes_only else self.gnn(latent)


class GNNActorCritic(nn.Module):
    """Actor-critic on observation graphs.

    Args:
        example: an observation graph (any number of worlds/agents) that fixes the feature widths.
        action_size: action dimensions per agent (2 for the swarm tasks).
        config: :class:`~ppo.config.PolicyConfig`.
        agent_type: the node type of the agents in heterogeneous graphs (``None``: homogeneous).

    Shapes, for a batch with ``G`` graphs and ``A`` agent nodes in total (world-major):
    ``action_mean -> [A, D]``, ``value -> [A]`` (``value_mode = "node"``) or ``[G]``.
    """

    def __init__(
        self, example: AnyGraph, action_size: int, config: PolicyConfig, agent_type: Optional[str] = None
    ) -> None:
        super().__init__()
        hetero = isinstance(example, HeteroGraphsTuple)
        if hetero and agent_type is None:
            raise ValueError("agent_type: heterogeneous observations need the agent node type")
        self.agent_type = agent_type if hetero else None
        self.value_mode = config.value_mode
        L = config.latent_size
        # Built and initialized on the CPU whatever the default device (move it with .to(device)):
        # the initial weights come from torch's seeded CPU generator, the same numbers on every device.
        with torch.device("cpu"):
            self.actor_trunk = GraphTrunk(example, config, self.agent_type)
            self.critic_trunk = None if config.share_gnn else GraphTrunk(example, config, self.agent_type)
            self.actor_head = MLP(list(config.actor_hidden_sizes), action_size, in_size=L, activation="tanh")
            self.critic_head = MLP(list(config.critic_hidden_sizes), 1, in_size=L, activation="tanh")
            self.log_std = nn.Parameter(torch.full((action_size,), float(config.log_std_init), device="cpu"))
            self._orthogonal_init()
        if config.compile:
            # The trunks are the cost (graphblocks containers are pytrees, so they compile); the heads are
            # two small MLPs. Module.compile keeps the parameter names, so checkpoints do not depend on it.
            for trunk in (self.actor_trunk, self.critic_trunk):
                if trunk is not None:
                    trunk.compile()

    # ---- initialization
    def _orthogonal_init(self) -> None:
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.orthogonal_(module.weight, gain=math.sqrt(2.0))
                nn.init.zeros_(module.bias)
        nn.init.orthogonal_(self.actor_head.linear_layers[-1].weight, gain=0.01)
        nn.init.orthogonal_(self.critic_head.linear_layers[-1].weight, gain=1.0)

    # ---- pieces
    def agent_latent(self, latent: Union[AnyGraph, Tensor, Mapping[str, Tensor]]) -> Tensor:
        """``[A, L]``: the latent features of the agent nodes, from a latent graph or its node features."""
        nodes = latent if isinstance(latent, (Tensor, Mapping)) else latent.nodes
        if isinstance(nodes, Mapping):
            assert self.agent_type is not None  # set for hetero observations
            nodes = nodes[self.agent_type]
        assert nodes is not None  # the trunk's encoder gives every agent node a latent
        return nodes

    def agent_graph_index(self, graph: AnyGraph) -> Tensor:
        """``[A]`` int64: the graph (world) of each agent node."""
        if isinstance(graph, HeteroGraphsTuple):
            assert self.agent_type is not None  # set for hetero observations
            return graph.node_graph_index(self.agent_type)
        return graph.node_graph_index()

    def _mean_from_latent(self, latent: Union[AnyGraph, Tensor, Mapping[str, Tensor]]) -> Tensor:
        return self.actor_head(self.agent_latent(latent))

    def _value_from_latent(self, latent: Union[AnyGraph, Tensor, Mapping[str, Tensor]], graph: AnyGraph) -> Tensor:
        node_values = self.critic_head(self.agent_latent(latent))  # [A, 1]
        if self.value_mode == "node":
            return node_values.squeeze(-1)
        per_graph = aggregate(node_values, self.agent_graph_index(graph), graph.num_graphs, self.value_mode)
        return per_graph.squeeze(-1)

    # ---- public API
    def action_mean(self, graph: AnyGraph) -> Tensor:
        """``[A, D]`` mean of the action distribution of every agent."""
        return self._mean_from_latent(self.actor_trunk(graph, nodes_only=True))

    def value(self, graph: AnyGraph) -> Tensor:
        """``[A]`` per-agent values or ``[G]`` per-world values (see ``value_mode``)."""
        trunk = self.critic_trunk if self.critic_trunk is not None else self.actor_trunk
        return self._value_from_latent(trunk(graph, nodes_only=True), graph)

    def mean_and_value(self, graph: AnyGraph) -> tuple[Tensor, Tensor]:
        """Both heads; the shared trunk (``share_gnn``) runs once."""
        actor_latent = self.actor_trunk(graph, nodes_only=True)
        critic_latent = actor_latent if self.critic_trunk is None else self.critic_trunk(graph, nodes_only=True)
        return self._mean_from_latent(actor_latent), self._value_from_latent(critic_latent, graph)

    @torch.no_grad()
    def act(
        self, graph: AnyGraph, deterministic: bool = False, generator: Optional[torch.Generator] = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Sample actions: ``(action [A, D], log_prob [A], value [A] or [G])``."""
        mean, value = self.mean_and_value(graph)
        if deterministic:
            action = mean
        else:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
            action = mean + torch.exp(self.log_std) * noise
        return action, gaussian_log_prob(action, mean, self.log_std), value

    def evaluate_actions(self, graph: AnyGraph, action: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """For the PPO update: ``(log_prob [A], entropy [A], value [A] or [G])`` with gradients."""
        mean, value = self.mean_and_value(graph)
        return gaussian_log_prob(action, mean, self.log_std), gaussian_entropy(self.log_std, mean.shape[0]), value
