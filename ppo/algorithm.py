"""PPO building blocks: rollout graph storage, GAE, the clipped PPO loss (TRL's loss: :mod:`ppo.trust_region`).

Pure functions on tensors, each small enough to check by hand (``tests/test_ppo_algorithm.py``).

Shared reward, per-agent or per-world values (MAPPO-style)
----------------------------------------------------------
The swarm reward is one scalar per world and step. With ``value_mode = "node"`` every agent gets
that shared reward, has its own value and its own GAE advantage ``[T, B, N]``. With a graph-wise
value (``mean | min | max``) there is one value and one advantage per world ``[T, B]``, and every
agent of the world uses that advantage. In both modes the policy loss is the mean over agents of
per-agent clipped surrogates (each agent's ratio ``pi(a_i|o)/pi_old(a_i|o)``, not the joint ratio).
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import torch
from torch import Tensor

from graphblocks import AnyGraph, GraphsTuple, HeteroGraphsTuple, batch, get_graph

__all__ = ["GraphStore", "compute_gae", "normalize_advantages", "ppo_loss", "value_loss"]


# ----------------------------------------------------------------------------- rollout storage


class GraphStore:
    """The observation graphs of a rollout, kept as one batch of ``T * B`` graphs.

    Graph ``t * B + b`` is world ``b`` at step ``t``. :meth:`select` builds the batched minibatch graph
    of any list of graph ids: :func:`graphblocks.get_graph` (a few ``index_select`` calls) for graphs of
    any sizes (culled); graphs of equal sizes are gathered as blocks (edge indices are stored local to
    their own graph for that), and graphs of one structure (fully connected) share one minibatch
    structure per minibatch size. The result is the same in every case.
    """

    def __init__(self, graphs: Sequence[AnyGraph]) -> None:
        big = batch(list(graphs))
        self.graph = big
        self.hetero = isinstance(big, HeteroGraphsTuple)
        self.num_graphs = big.num_graphs
        self.globals = big.globals
        # Keyed by node type / edge type; a homogeneous batch has the one key None / (None, None, None).
        self.nodes: dict[Any, Optional[Tensor]]
        self.n_node: dict[Any, Tensor]
        self._src_dst: dict[Any, tuple[Any, Any]]
        self._edge_graph: dict[Any, Tensor]
        node_start: dict[Any, Tensor]
        edge_keys: list[Any]
        edges: dict[Any, Optional[Tensor]]
        senders: dict[Any, Tensor]
        receivers: dict[Any, Tensor]
        n_edge: dict[Any, Tensor]
        if isinstance(big, GraphsTuple):
            self.nodes = {None: big.nodes}
            self.n_node = {None: big.n_node}
            node_start = {None: torch.cumsum(big.n_node, 0) - big.n_node}
            edge_keys = [(None, None, None)]
            edges = {edge_keys[0]: big.edges}
            senders = {edge_keys[0]: big.senders}
            receivers = {edge_keys[0]: big.receivers}
            n_edge = {edge_keys[0]: big.n_edge}
            self._src_dst = {edge_keys[0]: (None, None)}
            self._edge_graph = {edge_keys[0]: big.edge_graph_index()}
        else:
            self.nodes = dict(big.nodes)
            self.n_node = dict(big.n_node)
            node_start = {t: torch.cumsum(c, 0) - c for t, c in big.n_node.items()}
            edge_keys = list(big.edge_types)
            edges, senders, receivers, n_edge = (
                dict(big.edges),
                dict(big.senders),
                dict(big.receivers),
                dict(big.n_edge),
            )
            self._src_dst = {et: (et.src, et.dst) for et in edge_keys}
            self._edge_graph = {et: big.edge_graph_index(et) for et in edge_keys}
        self.node_start = node_start
        self.edges = edges
        self.n_edge = n_edge
        self.edge_start = {k: torch.cumsum(c, 0) - c for k, c in n_edge.items()}
        # Edge endpoints relative to the first node of their own graph.
        self.local_senders: dict[Any, Tensor] = {}
        self.local_receivers: dict[Any, Tensor] = {}
        for k in edge_keys:
            src, dst = self._src_dst[k]
            g = self._edge_graph[k]
            self.local_senders[k] = senders[k] - node_start[src].index_select(0, g)
            self.local_receivers[k] = receivers[k] - node_start[dst].index_select(0, g)
        # Fast paths (the same numbers, less index arithmetic): when every graph has the same node and
        # edge counts (swarm observations unless radius-culled), rows are gathered as blocks of [G, n, F]
        # views; when the edge endpoints are the same in every graph too (no culling), every minibatch of
        # m graphs has the same structure, so it is built once per m and reused, with its structure cache
        # (layout detection, segment counts), by all later minibatches of that size.
        self.node_size = _common_size(self.n_node)
        self.edge_size = edge_size = _common_size(self.n_edge)
        self.uniform = self.node_size is not None and edge_size is not None
        self.same_structure = (
            edge_size is not None
            and self.uniform
            and all(
                _same_rows(index[k], self.num_graphs, edge_size[k])
                for index in (self.local_senders, self.local_receivers)
                for k in edge_keys
            )
        )
        self._structures: dict[int, AnyGraph] = {}

    def select(self, ids: Tensor) -> AnyGraph:
        """The graphs ``ids [m]`` (int64, any order) as one batched container, in that order."""
        if not self.uniform:
            return self._select_any(ids)
        if not self.same_structure:
            return self._select_uniform(ids)
        structure = self._structures.get(ids.shape[0])
        if structure is None:
            self._structures[ids.shape[0]] = graph = self._select_uniform(ids)
            return graph
        nodes, edges, globals_ = self._select_features(ids)
        if not self.hetero:
            return structure.replace(nodes=nodes[None], edges=edges[(None, None, None)], globals=globals_)
        return structure.replace(nodes=nodes, edges=edges, globals=globals_)

    def _select_any(self, ids: Tensor) -> AnyGraph:
        """:meth:`select` for graphs of any sizes (radius-culled observations)."""
        return get_graph(self.graph, ids)

    def _select_features(self, ids: Tensor) -> tuple[dict, dict, Optional[Tensor]]:
        """Node, edge and global features of the graphs ``ids`` when every graph has the same sizes."""
        assert self.node_size is not None and self.edge_size is not None  # only called when uniform
        G, node_size, edge_size = self.num_graphs, self.node_size, self.edge_size
        nodes = {t: None if x is None else _gather_blocks(x, ids, node_size[t], G) for t, x in self.nodes.items()}
        edges = {k: None if e is None else _gather_blocks(e, ids, edge_size[k], G) for k, e in self.edges.items()}
        globals_ = None if self.globals is None else self.globals.index_select(0, ids)
        return nodes, edges, globals_

    def _select_uniform(self, ids: Tensor) -> AnyGraph:
        """:meth:`select` when every graph has the same sizes: block gathers, no segment arithmetic."""
        nodes, edges, globals_ = self._select_features(ids)
        assert self.node_size is not None and self.edge_size is not None  # only called when uniform
        m = ids.shape[0]
        position = torch.arange(m, device=ids.device).unsqueeze(1)  # [m, 1]: the place of each graph in the minibatch
        senders: dict[Any, Tensor] = {}
        receivers: dict[Any, Tensor] = {}
        for k in self.edges:
            src, dst = self._src_dst[k]
            e = self.edge_size[k]
            senders[k] = (
                _gather_blocks(self.local_senders[k], ids, e, self.num_graphs).view(m, e)
                + position * self.node_size[src]
            ).reshape(-1)
            receivers[k] = (
                _gather_blocks(self.local_receivers[k], ids, e, self.num_graphs).view(m, e)
                + position * self.node_size[dst]
            ).reshape(-1)
        n_node = {t: c.index_select(0, ids) for t, c in self.n_node.items()}
        n_edge = {k: c.index_select(0, ids) for k, c in self.n_edge.items()}
        return self._container(nodes, n_node, edges, senders, receivers, n_edge, globals_)

    def _container(
        self,
        nodes: dict,
        n_node: dict,
        edges: dict,
        senders: dict,
        receivers: dict,
        n_edge: dict,
        globals_: Optional[Tensor],
    ) -> AnyGraph:
        if not self.hetero:
            k = (None, None, None)
            return GraphsTuple(
                nodes=nodes[None],
                edges=edges[k],
                senders=senders[k],
                receivers=receivers[k],
                globals=globals_,
                n_node=n_node[None],
                n_edge=n_edge[k],
            )
        return HeteroGraphsTuple(
            nodes=nodes,
            n_node=n_node,
            edges=edges,
            senders=senders,
            receivers=receivers,
            n_edge=n_edge,
            globals=globals_,
        )


def _common_size(counts: dict) -> Optional[dict]:
    """``{key: n}`` when every graph has ``n`` rows of each key (one host sync per key), else ``None``."""
    sizes = {}
    for key, c in counts.items():
        if not bool((c == c[0]).all()):
            return None
        sizes[key] = int(c[0])
    return sizes


def _same_rows(index: Tensor, num_graphs: int, size: int) -> bool:
    """Whether ``index [G * size]``, viewed as ``[G, size]``, has the same row for every graph."""
    rows = index.view(num_graphs, size)
    return bool((rows == rows[:1]).all())


def _gather_blocks(x: Tensor, ids: Tensor, size: int, num_graphs: int) -> Tensor:
    """The ``size`` consecutive rows of each graph ``ids`` of ``x [G * size, ...]``, in that order."""
    return x.view((num_graphs, size) + x.shape[1:]).index_select(0, ids).reshape((-1,) + x.shape[1:])


# ----------------------------------------------------------------------------- GAE


def compute_gae(
    rewards: Tensor,
    values: Tensor,
    next_values: Tensor,
    terminated: Tensor,
    dones: Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[Tensor, Tensor]:
    """Generalized advantage estimation over a rollout of ``T`` steps.

    Args (all ``[T, ...]``, the trailing shape ``[B]`` or ``[B, N]``):
        rewards: reward of step ``t``.
        values: ``V(o_t)``.
        next_values: ``V`` of the true successor of ``o_t`` in the same episode: ``V(o_{t+1})``
            normally, ``V(info["final_obs"])`` where the episode ended at ``t`` (truncation
            bootstraps from it), and ``V(o_T)`` for the last step.
        terminated: the episode reached a terminal state at ``t`` (no bootstrap: future value 0).
        dones: the episode ended at ``t`` (terminated or truncated): GAE stops accumulating there.

    ``delta_t = r_t + gamma (1 - terminated_t) V_next_t - V_t``,
    ``A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}``, ``returns = A + V``.
    """
    not_terminal = 1.0 - terminated.to(values.dtype)
    not_done = 1.0 - dones.to(values.dtype)
    advantages = torch.zeros_like(values)
    last = torch.zeros_like(values[0])
    for t in reversed(range(values.shape[0])):
        delta = rewards[t] + gamma * not_terminal[t] * next_values[t] - values[t]
        last = delta + gamma * gae_lambda * not_done[t] * last
        advantages[t] = last
    return advantages, advantages + values


# ----------------------------------------------------------------------------- loss


def normalize_advantages(advantages: Tensor, eps: float = 1e-8) -> Tensor:
    """``(A - mean) / (std + eps)`` over all entries (CleanRL: per minibatch; unbiased std)."""
    if advantages.numel() < 2:
        return advantages - advantages.mean()
    return (advantages - advantages.mean()) / (advantages.std() + eps)


def value_loss(new_values: Tensor, old_values: Tensor, returns: Tensor, clip_coef: float, clip_vloss: bool) -> Tensor:
    """``0.5 mean((V - R)^2)``; clipped: ``0.5 mean(max((V - R)^2, (V_old + clip(V - V_old, +-eps) - R)^2))``."""
    v_loss_unclipped = (new_values - returns).pow(2)
    if not clip_vloss:
        return 0.5 * v_loss_unclipped.mean()
    v_clipped = old_values + torch.clamp(new_values - old_values, -clip_coef, clip_coef)
    v_loss_clipped = (v_clipped - returns).pow(2)
    return 0.5 * torch.max(v_loss_unclipped, v_loss_clipped).mean()


def ppo_loss(
    new_log_prob: Tensor,
    old_log_prob: Tensor,
    advantages: Tensor,
    entropy: Tensor,
    new_values: Tensor,
    old_values: Tensor,
    returns: Tensor,
    clip_coef: float,
    clip_vloss: bool,
    vf_coef: float,
    ent_coef: float,
) -> tuple[Tensor, dict[str, Tensor]]:
    """The PPO objective to minimize, and diagnostics.

    ``new_log_prob``, ``old_log_prob``, ``advantages``, ``entropy``: one entry per agent ``[A]``
    (advantages already broadcast to agents and normalized if wanted). ``new_values``,
    ``old_values``, ``returns``: ``[A]`` or ``[G]``.

    - policy: ``mean(max(-A r, -A clip(r, 1 - eps, 1 + eps)))`` with ``r = exp(new - old)``
    - value: :func:`value_loss`
    - loss: ``policy - ent_coef * mean(entropy) + vf_coef * value``
    """
    log_ratio = new_log_prob - old_log_prob
    ratio = log_ratio.exp()
    pg_loss1 = -advantages * ratio
    pg_loss2 = -advantages * torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef)
    pg_loss = torch.max(pg_loss1, pg_loss2).mean()

    v_loss = value_loss(new_values, old_values, returns, clip_coef, clip_vloss)
    entropy_loss = entropy.mean()
    loss = pg_loss - ent_coef * entropy_loss + vf_coef * v_loss
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()  # the k3 estimator (Schulman's blog)
        clipfrac = ((ratio - 1.0).abs() > clip_coef).float().mean()
    stats = {
        "policy_loss": pg_loss.detach(),
        "value_loss": v_loss.detach(),
        "entropy": entropy_loss.detach(),
        "approx_kl": approx_kl,
        "clipfrac": clipfrac,
    }
    return loss, stats
