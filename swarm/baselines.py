"""Scripted baseline policies: the reference points learned policies are compared with.

A policy is a callable ``policy(obs, env) -> actions [B, N, 2]`` (:data:`Policy`), the shape
:func:`swarm.rollout`, :func:`swarm.render_episode` and ``ppo.run_episodes`` take. The baselines
read the env's state (positions, evaders) rather than the observation graph:

- :func:`random_policy`: uniform random actions (any task);
- :func:`gather_policy`: each agent heads for the mean minimum-image offset of the others (rendezvous);
- :func:`spread_policy`: each agent runs away from the others, inverse-square weighted (dispersion);
- :func:`chase_policy`: each agent runs at full speed toward its nearest active evader (pursuit);
- :func:`hop_limited_chase_policy`: chase, but only of the evaders an agent could know of after ``hops``
  rounds of message passing on the observation graph; the others stand still (pursuit);
- :func:`herd_policy`: each agent pushes its nearest stray box toward its cluster's centroid (box clustering);
- :func:`voronoi_pursuit_policy`: the agents next to the evader's Voronoi cell shrink it (Zhou et al.
  2016), the others chase (pursuit).
"""

from __future__ import annotations

from typing import Any, Callable

import torch
from torch import Tensor

from .evaders import bisector_interval, ridge_sites
from .geometry import minimum_image, vector_norm

__all__ = [
    "Policy",
    "chase_policy",
    "gather_policy",
    "hop_limited_chase_policy",
    "herd_policy",
    "random_policy",
    "spread_policy",
    "voronoi_pursuit_policy",
]

#: ``policy(obs, env) -> actions [B, N, 2]``.
Policy = Callable[[Any, Any], Tensor]


def random_policy(seed: int = 0) -> Policy:
    """Uniform random actions in ``[-1, 1]^2`` from a private generator seeded with ``seed``.

    Drawn on the CPU (the same actions whatever the env's device), then moved to the env's device."""
    g = torch.Generator(device="cpu").manual_seed(seed)

    def policy(obs: Any, env: Any) -> Tensor:
        u = torch.rand(env.num_envs, env.num_agents, 2, generator=g, dtype=env.dtype, device="cpu")
        return (u * 2 - 1).to(env.device)

    return policy


def _unit(v: Tensor) -> Tensor:
    n = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    return torch.where(n > 1e-9, v / n.clamp(min=1e-9), torch.zeros_like(v))


def gather_policy(gain: float = 1.0) -> Policy:
    """Each agent moves toward the mean minimum-image offset of the other agents (rendezvous baseline).

    Speed ``min(1, gain * |offset| / max_speed)`` so the swarm does not overshoot its meeting point.
    """

    def policy(obs: Any, env: Any) -> Tensor:
        p = env.positions
        v = minimum_image(p[:, None, :, :] - p[:, :, None, :], env.world_size, env.torus)  # [B, N, N, 2]
        offset = v.sum(2) / max(1, env.num_agents - 1)
        speed = (gain * torch.linalg.vector_norm(offset, dim=-1, keepdim=True) / env.max_speed).clamp(max=1.0)
        return _unit(offset) * speed

    return policy


def spread_policy() -> Policy:
    """Each agent runs at full speed away from the others, weighted by inverse square distance
    (minimum image): a scripted dispersion baseline."""

    def policy(obs: Any, env: Any) -> Tensor:
        p = env.positions
        v = minimum_image(p[:, None, :, :] - p[:, :, None, :], env.world_size, env.torus)  # [B, N, N, 2]: i -> j
        d2 = (v * v).sum(-1, keepdim=True)
        push = -(v / d2.clamp(min=1e-9).pow(1.5)).sum(2)  # self-offsets are 0 and add nothing
        return _unit(push)

    return policy


def chase_policy() -> Policy:
    """Pursuit baseline: every agent runs at full speed toward its nearest (active) evader."""

    def policy(obs: Any, env: Any) -> Tensor:
        v = minimum_image(
            env.evader_positions[:, None, :, :] - env.positions[:, :, None, :], env.world_size, env.torus
        )  # [B, N, M, 2]
        d = torch.linalg.vector_norm(v, dim=-1).masked_fill(~env.evader_active[:, None, :], float("inf"))
        idx = d.argmin(-1)  # [B, N]
        target = torch.gather(v, 2, idx[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
        return _unit(target)

    return policy


def hop_limited_chase_policy(hops: int) -> Policy:
    """Chase with the information ``hops`` message-passing hops can carry (pursuit): a scripted upper bound.

    Agent ``i`` knows of evader ``m`` if the observation graph has a path ``m -> ... -> i`` of at most
    ``hops`` edges: the evader -> agent edge of an agent that observes it, then agent -> agent edges (the
    graph ``obs`` as the env culls it, e.g. with ``evader_edge_radius`` and radius culling). It runs at full
    speed toward the nearest evader it knows of (true minimum-image position, as :func:`chase_policy`);
    an agent that knows of none stands still. ``hops >= 1`` (int). With every edge present (no culling)
    any ``hops >= 1`` is :func:`chase_policy`.
    """
    if isinstance(hops, bool) or not isinstance(hops, int) or hops < 1:
        raise ValueError(f"hops: expected an int >= 1, got {hops!r}")

    def policy(obs: Any, env: Any) -> Tensor:
        B, N, M = env.num_envs, env.num_agents, env.num_evaders
        ea, aa = (t for t in obs.edge_types if t.src != t.dst), (t for t in obs.edge_types if t.src == t.dst)
        evader_edges, agent_edges = next(ea), next(aa)
        known = torch.zeros(B * N, M, dtype=torch.int32, device=env.device)  # [B N, M]: paths to evader m
        known[obs.receivers[evader_edges], obs.senders[evader_edges] % M] = 1
        s, r = obs.senders[agent_edges], obs.receivers[agent_edges]
        for _ in range(hops - 1):
            known = known.index_add(0, r, known[s]).clamp_(max=1)
        known_b = known.reshape(B, N, M).bool() & env.evader_active[:, None, :]
        v = minimum_image(
            env.evader_positions[:, None, :, :] - env.positions[:, :, None, :], env.world_size, env.torus
        )  # [B, N, M, 2]
        d = torch.linalg.vector_norm(v, dim=-1).masked_fill(~known_b, float("inf"))
        idx = d.argmin(-1)  # [B, N]
        target = torch.gather(v, 2, idx[..., None, None].expand(-1, -1, 1, 2)).squeeze(2)
        return torch.where(known_b.any(-1, keepdim=True), _unit(target), torch.zeros_like(target))

    return policy


def _cluster_centroids(env: Any) -> Tensor:
    """``[B, C, 2]`` centroid of each cluster's boxes (torus: the circular mean of each coordinate)."""
    q, W = env.box_positions, env.world_size
    one_hot = torch.nn.functional.one_hot(env.box_clusters, env.num_clusters).to(q.dtype)  # [M, C]
    weights = one_hot / one_hot.sum(0)
    if not env.torus:
        return torch.einsum("bmx,mc->bcx", q, weights)
    angle = q * (2 * torch.pi / W)
    mean_cos = torch.einsum("bmx,mc->bcx", torch.cos(angle), weights)
    mean_sin = torch.einsum("bmx,mc->bcx", torch.sin(angle), weights)
    return torch.remainder(torch.atan2(mean_sin, mean_cos) * (W / (2 * torch.pi)), W)


def _detour(to_behind: Tensor, goal: Tensor, behind_offset: float, r: float) -> Tensor:
    """``to_behind [B, N, 2]`` (agent -> the point behind its box), replaced by a step around the box's disc
    where the agent is within ``1.3 r`` of the box and not behind it (``goal``: box -> centroid)."""
    g = _unit(goal)
    to_box = to_behind + behind_offset * g  # agent -> box centre
    dist = torch.linalg.vector_norm(to_box, dim=-1, keepdim=True)
    u = _unit(to_box)
    behind = (u * g).sum(-1, keepdim=True) > 0.9  # on the far side from the centroid: pushing is fine
    tangent = torch.stack([-u[..., 1], u[..., 0]], dim=-1)
    tangent = torch.where((tangent * to_behind).sum(-1, keepdim=True) < 0, -tangent, tangent)
    around = tangent * r + u * (dist - 1.2 * r)  # along the disc, pulled to 1.2 r from its centre
    return torch.where((dist < 1.3 * r) & ~behind, around, to_behind)


def herd_policy(detour: bool = True) -> Policy:
    """Box clustering baseline: each agent herds its nearest stray box toward the box's cluster centroid.

    A box is stray while it is more than ``box_radius`` from its cluster's centroid. The agent heads for
    the point half a radius behind the box (seen from the centroid) and, once within a quarter radius of
    it, moves toward the centroid, so that it pushes the box straight at it. With ``detour`` an agent
    that comes within 1.3 box radii of its box from the wrong side circles around the disc (just outside
    it, so it does not push) instead of crossing it, which would push the box away. Agents with no stray
    box left stand still. Several agents may herd the same box.
    """

    def policy(obs: Any, env: Any) -> Tensor:
        W, torus, r = env.world_size, env.torus, env.box_radius
        q = env.box_positions  # [B, M, 2]
        goal = minimum_image(_cluster_centroids(env)[:, env.box_clusters] - q, W, torus)  # box -> centroid
        goal_distance = torch.linalg.vector_norm(goal, dim=-1)  # [B, M]
        behind = q - 0.5 * r * _unit(goal)  # where to stand to push the box at its centroid
        to_behind = minimum_image(behind[:, None] - env.positions[:, :, None], W, torus)  # [B, N, M, 2]
        d = torch.linalg.vector_norm(to_behind, dim=-1).masked_fill(~(goal_distance > r)[:, None], float("inf"))
        target = d.argmin(-1, keepdim=True)  # [B, N, 1]
        has_target = torch.isfinite(d.gather(-1, target)).squeeze(-1)[..., None]  # [B, N, 1]
        pick = target[..., None].expand(-1, -1, 1, 2)
        approach = to_behind.gather(2, pick).squeeze(2)  # [B, N, 2]
        push = goal[:, None].expand(-1, env.num_agents, -1, -1).gather(2, pick).squeeze(2)
        if detour:
            approach = _detour(approach, push, 0.5 * r, r)
        approach_len = torch.linalg.vector_norm(approach, dim=-1, keepdim=True)
        push_len = torch.linalg.vector_norm(push, dim=-1, keepdim=True)
        pushing = approach_len < 0.25 * r
        # no overshoot: slow down for the last step to the approach point or to the centroid
        step = torch.where(pushing, push_len, approach_len)
        action = torch.where(pushing, _unit(push), _unit(approach)) * (step / env.max_speed).clamp(max=1.0)
        return torch.where(has_target, action, torch.zeros_like(action))

    return policy


def voronoi_pursuit_policy() -> Policy:
    """Pursuit baseline after Zhou et al. 2016 ("Cooperative pursuit with Voronoi partitions").

    Each agent takes its nearest active evader (as :func:`chase_policy`). An agent whose Voronoi cell shares
    a ridge (a boundary segment) with that evader's cell runs at full speed toward the ridge's midpoint:
    Zhou et al.'s area-minimizing move, which shrinks the evader's cell from every side at once; an agent
    without a shared ridge runs straight at the evader. The cell is the evader's among all agents, on a
    torus in ma_envs' 2W tiling (:func:`swarm.evaders.ridge_sites`: 4 images per agent, so the images
    across the border cut it too), each agent's ridge taken on the bisector with its nearest image
    (:func:`swarm.evaders.bisector_interval`). Other evaders do not enter the cell.
    """

    def policy(obs: Any, env: Any) -> Tensor:
        B, N, M = env.num_envs, env.num_agents, env.evader_positions.shape[1]
        offsets, box = ridge_sites(env.evader_positions, env.positions, env.world_size, env.torus)  # [B, M, S, 2]
        S = offsets.shape[2]
        images = offsets.reshape(B, M, S // N, N, 2)
        nearest_image = vector_norm(images).argmin(2)  # [B, M, N]: each agent's nearest image (minimum image)
        p = torch.gather(images, 2, nearest_image[:, :, None, :, None].expand(B, M, 1, N, 2)).squeeze(2)
        own_site = nearest_image * N + torch.arange(N, device=p.device)  # [B, M, N]
        q = offsets[:, :, None].expand(B, M, N, S, 2)
        use = torch.arange(S, device=p.device) != own_site[..., None]  # [B, M, N, S]
        t_lo, t_hi = bisector_interval(p, q, use, box[:, :, None].expand(B, M, N, 4), env.world_size)
        shares_ridge = (t_hi > t_lo)[..., None]
        tau = torch.stack([-p[..., 1], p[..., 0]], dim=-1)
        midpoint = 0.5 * p + (0.5 * (t_lo + t_hi)).clamp(-1e3, 1e3)[..., None] * tau  # from the evader
        toward = torch.where(shares_ridge, midpoint - p, -p)  # [B, M, N, 2]: agent -> target
        d = vector_norm(p).masked_fill(~env.evader_active[:, :, None], float("inf"))  # [B, M, N]
        target = d.argmin(1)  # [B, N] nearest active evader
        move = torch.gather(toward, 1, target[:, None, :, None].expand(B, 1, N, 2)).squeeze(1)
        return _unit(move)

    return policy
