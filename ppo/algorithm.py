"""PPO building blocks: rollout graph storage, GAE, the clipped PPO loss.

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

from typing import Sequence, Union

import torch
from torch import Tensor

from graphblocks import GraphsTuple, HeteroGraphsTuple, batch

__all__ = ["GraphStore", "compute_gae", "normalize_advantages", "ppo_loss", "segment_rows"]

AnyGraph = Union[GraphsTuple, HeteroGraphsTuple]


# ----------------------------------------------------------------------------- rollout storage


def segment_rows(starts: Tensor, counts: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Rows of the segments ``[starts[i], starts[i] + counts[i])``, concatenated in order.

    Returns ``(rows [R], segment [R], new_offsets [m])``: the source rows, the position ``i`` of
    the segment each row came from, and where each segment starts in the output.
    """
    new_offsets = torch.cumsum(counts, 0) - counts
    total = int(counts.sum())
    device = counts.device
    segment = torch.repeat_interleave(torch.arange(counts.shape[0], device=device), counts, output_size=total)
    rows = starts.index_select(0, segment) + torch.arange(total, device=device) - new_offsets.index_select(0, segment)
    return rows, segment, new_offsets


class GraphStore:
    """The observation graphs of a rollout, kept as one batch of ``T * B`` graphs.

    Graph ``t * B + b`` is world ``b`` at step ``t``. Edge indices are stored local to their own
    graph, so :meth:`select` builds the batched minibatch graph of any list of graph ids with a
    few ``index_select`` calls, whatever the structure of each graph (culled or fully connected).
    """

    def __init__(self, graphs: Sequence[AnyGraph]) -> None:
        big = batch(list(graphs))
        self.hetero = isinstance(big, HeteroGraphsTuple)
        self.num_graphs = big.num_graphs
        self.globals = big.globals
        if not self.hetero:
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
            edges, senders, receivers, n_edge = dict(big.edges), dict(big.senders), dict(big.receivers), dict(big.n_edge)
            self._src_dst = {et: (et.src, et.dst) for et in edge_keys}
            self._edge_graph = {et: big.edge_graph_index(et) for et in edge_keys}
        self.node_start = node_start
        self.edges = edges
        self.n_edge = n_edge
        self.edge_start = {k: torch.cumsum(c, 0) - c for k, c in n_edge.items()}
        # Edge endpoints relative to the first node of their own graph.
        self.local_senders, self.local_receivers = {}, {}
        for k in edge_keys:
            src, dst = self._src_dst[k]
            g = self._edge_graph[k]
            self.local_senders[k] = senders[k] - node_start[src].index_select(0, g)
            self.local_receivers[k] = receivers[k] - node_start[dst].index_select(0, g)

    def select(self, ids: Tensor) -> AnyGraph:
        """The graphs ``ids [m]`` (int64, any order) as one batched container, in that order."""
        nodes, n_node, new_node_offsets = {}, {}, {}
        for t, x in self.nodes.items():
            counts = self.n_node[t].index_select(0, ids)
            rows, _, offsets = segment_rows(self.node_start[t].index_select(0, ids), counts)
            nodes[t] = None if x is None else x.index_select(0, rows)
            n_node[t] = counts
            new_node_offsets[t] = offsets
        edges, senders, receivers, n_edge = {}, {}, {}, {}
        for k, e in self.edges.items():
            src, dst = self._src_dst[k]
            counts = self.n_edge[k].index_select(0, ids)
            rows, segment, _ = segment_rows(self.edge_start[k].index_select(0, ids), counts)
            edges[k] = None if e is None else e.index_select(0, rows)
            senders[k] = self.local_senders[k].index_select(0, rows) + new_node_offsets[src].index_select(0, segment)
            receivers[k] = self.local_receivers[k].index_select(0, rows) + new_node_offsets[dst].index_select(0, segment)
            n_edge[k] = counts
        globals_ = None if self.globals is None else self.globals.index_select(0, ids)
        if not self.hetero:
            k = (None, None, None)
            return GraphsTuple(nodes=nodes[None], edges=edges[k], senders=senders[k], receivers=receivers[k],
                               globals=globals_, n_node=n_node[None], n_edge=n_edge[k])
        return HeteroGraphsTuple(nodes=nodes, n_node=n_node, edges=edges, senders=senders, receivers=receivers,
                                 n_edge=n_edge, globals=globals_)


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
    - value: ``0.5 mean((V - R)^2)``; clipped: ``0.5 mean(max((V - R)^2, (V_old + clip(V - V_old, +-eps) - R)^2))``
    - loss: ``policy - ent_coef * mean(entropy) + vf_coef * value``
    """
    log_ratio = new_log_prob - old_log_prob
    ratio = log_ratio.exp()
    pg_loss1 = -advantages * ratio
    pg_loss2 = -advantages * torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef)
    pg_loss = torch.max(pg_loss1, pg_loss2).mean()

    v_loss_unclipped = (new_values - returns).pow(2)
    if clip_vloss:
        v_clipped = old_values + torch.clamp(new_values - old_values, -clip_coef, clip_coef)
        v_loss_clipped = (v_clipped - returns).pow(2)
        v_loss = 0.5 * torch.max(v_loss_unclipped, v_loss_clipped).mean()
    else:
        v_loss = 0.5 * v_loss_unclipped.mean()

    entropy_loss = entropy.mean()
    loss = pg_loss - ent_coef * entropy_loss + vf_coef * v_loss
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()  # the k3 estimator (Schulman's blog)
        clipfrac = ((ratio - 1.0).abs() > clip_coef).float().mean()
    stats = {"policy_loss": pg_loss.detach(), "value_loss": v_loss.detach(), "entropy": entropy_loss.detach(),
             "approx_kl": approx_kl, "clipfrac": clipfrac}
    return loss, stats
