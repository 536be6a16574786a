"""Box clustering (Ruede et al. 2021; thesis 7.2): agents push boxes so that each cluster's boxes meet.

State: agents as in :class:`swarm.env.SwarmEnv`, plus ``box_positions [B, M, 2]`` and
``box_velocities [B, M, 2]`` (last displacement / the agents' max speed). Box ``j`` belongs to cluster
``j % C`` (``box_clusters [M]``, fixed), so clusters differ in size by at most one box.

Push model (simple contact dynamics, vectorized over worlds, agents and boxes): boxes are discs of
radius ``r = box_radius``, agents are points. After the agents moved by ``delta_i`` (their actual
displacement, minimum image), agent ``i`` pushes box ``m`` when its new position is inside the disc
(``d_im < r``, ``u_im`` the unit vector agent -> box centre) and it moved toward the centre: the push
is ``max(0, delta_i . u_im) u_im``. A box moves by the sum of its pushes, clipped to the agents' max
speed, and wraps (torus) or is clipped to the world (bordered) like the agents. Boxes do not push or
block boxes (they may overlap), agents pass through boxes, and an agent exactly at a centre or
standing still pushes nothing. With ``r`` above half the agents' step an agent cannot jump over a box
in one step.

Reward (shared by the agents of a world):

    reward = -(c_v * mean_i |a_i|^2 + c_d * D + c_a * mean_i min_m d_im / W) + c_p * (D_before - D)

with ``D = sum_c mean_{j<k in c} d_jk / W`` the summed cluster distance after the push (``D_before``:
before it), ``d_jk`` the (minimum-image) distance of boxes ``j`` and ``k`` and ``d_im`` the distance of
agent ``i`` to box ``m`` after the push (``c_a = approach_coef``, ``c_p = progress_coef``, both default 0:
the thesis' reward). The progress term is potential-based shaping (Ng et al. 1999) with the potential
``-c_p D`` (for gamma = 1): it pays each push at once, and an episode's shaped return is the plain one
plus ``c_p (D_0 - D_T)``, its decrease of the cluster distance.

``behind_coef = c_b > 0`` adds ``c_b mean_i (g_i(before) - g_i(after))``, with ``g_i`` agent ``i``'s distance / W
to the nearest *push point* (:func:`push_points`: half a box radius behind a box, on the side away from its
cluster mates, where a push moves it straight toward them): potential-based shaping with the potential
``-c_b mean_i g_i`` that leads agents behind the boxes (default 0).

Per-agent rewards (``agent_rewards = True``; the shared reward is unchanged): ``info["agent_reward"] [B, N]``,

    r_i = -(c_v |a_i|^2 + c_d D + c_a min_m d_im / W) + c_p (D_{-i} - D)

(plus ``c_b (g_i(before) - g_i(after))``) with ``D_{-i}`` the summed cluster distance had agent ``i``
pushed nothing this step (the other agents' pushes summed and clipped as above): a difference reward
(Wolpert and Tumer 2002), so only the agents that pushed get the push's progress. The mean over agents
of the terms other than the progress term is the shared reward's.

Observation: one :class:`graphblocks.HeteroGraphsTuple` with node types ``"agent"`` and ``"box"``, both
with the columns ``[1, one-hot cluster (C), [position / W], [velocity / max speed]]`` (agents: a zero
one-hot), and edge types ``EdgeType("agent", "agent")`` (culled as in rendezvous) and
``EdgeType("box", "agent")`` (an agent receives from all boxes, those within ``radius``, or its
``min(k, M)`` nearest boxes), edge features ``(p_sender - p_receiver) / W`` and distance / W.

Start: ``"random"``: boxes uniform in ``[m W, (1-m) W]^2`` like the agents (``near_box_start = p > 0``:
then each agent with probability ``p`` is moved into a random box, uniform in its disc; an easier start
for training, default 0); ``"circle"``: boxes evenly on a
circle of diameter W/4 (box ``j`` at angle ``pi / M + 2 pi j / M``, so neighbours belong to different
clusters), fixed.

Info metrics ``[B]``: ``cluster_distance`` (``sum_c`` of the mean pairwise box distance, units of W),
``max_cluster_distance`` (the largest cluster's mean), ``velocity_penalty``. Episodes end at
``max_steps``; success (``success_name = "clustered"``): the episode ends with
``max_cluster_distance <= success_distance``.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from graphblocks import EdgeType, HeteroGraphsTuple

from .config import BoxClusteringConfig
from .env import SwarmEnv
from .geometry import circle_positions, minimum_image, pairwise_distances, uniform_positions, vector_norm, wrap
from .pursuit import AGENT, AGENT_TO_AGENT
from .rewards import velocity_penalty

__all__ = [
    "BOX",
    "BOX_TO_AGENT",
    "BoxClusteringEnv",
    "agent_pushes",
    "box_pushes",
    "clip_push",
    "cluster_mean_distances",
]

BOX = "box"
BOX_TO_AGENT = EdgeType(BOX, AGENT)


def agent_pushes(offsets: Tensor, displacements: Tensor, box_radius: float) -> Tensor:
    """``[B, N, M, 2]`` each agent's push on each box (module docstring), before the sum and the clip.

    ``offsets [B, N, M, 2]``: box centre - agent position (minimum image, after the agents moved);
    ``displacements [B, N, 2]``: the agents' displacement of this step.
    """
    d = vector_norm(offsets)  # [B, N, M]
    touching = (d < box_radius) & (d > 0)
    unit = offsets / d.clamp(min=1e-12)[..., None]
    along = (displacements[:, :, None, :] * unit).sum(-1).clamp(min=0) * touching  # [B, N, M]
    return along[..., None] * unit


def clip_push(push: Tensor, max_speed: float) -> Tensor:
    """``push [..., 2]`` with its length clipped to ``max_speed``."""
    length = vector_norm(push)[..., None]
    return push * (length.clamp(max=max_speed) / length.clamp(min=1e-12))


def box_pushes(offsets: Tensor, displacements: Tensor, box_radius: float, max_speed: float) -> Tensor:
    """``[B, M, 2]`` box displacements of the push model (module docstring), clipped to ``max_speed``.

    ``offsets [B, N, M, 2]``: box centre - agent position (minimum image, after the agents moved);
    ``displacements [B, N, 2]``: the agents' displacement of this step.
    """
    return clip_push(agent_pushes(offsets, displacements, box_radius).sum(1), max_speed)


def push_points(
    box_positions: Tensor, clusters: Tensor, num_clusters: int, depth: float, world_size: float, torus: bool
) -> Tensor:
    """``[B, M, 2]`` each box's push point: ``depth`` (world units) behind its centre, on the side away from
    the mean position of its cluster mates (minimum image), where a push moves it straight toward them.

    ``box_positions [B, M, 2]``, ``clusters [M]`` int64 in ``[0, C)``, every cluster with >= 2 boxes.
    """
    rel = minimum_image(
        box_positions[:, None] - box_positions[:, :, None], world_size, torus
    )  # [B, M(j), M(k), 2]: k - j
    mates = (clusters[:, None] == clusters[None, :]).to(box_positions.dtype)  # [M, M], the diagonal's rel is 0
    toward = (rel * mates[None, ..., None]).sum(2) / (mates.sum(1)[None, :, None] - 1)  # [B, M, 2]
    unit = toward / vector_norm(toward).clamp(min=1e-12)[..., None]
    return wrap(box_positions - depth * unit, world_size, torus)


def cluster_mean_distances(distances: Tensor, clusters: Tensor, num_clusters: int) -> Tensor:
    """``[B, C]`` mean pairwise distance of each cluster's boxes.

    ``distances [B, M, M]`` (zero diagonal), ``clusters [M]`` int64 in ``[0, C)``, every cluster with >= 2 boxes.
    """
    one_hot = torch.nn.functional.one_hot(clusters, num_clusters).to(distances.dtype)  # [M, C]
    sums = torch.einsum("bjk,jc,kc->bc", distances, one_hot, one_hot) / 2  # each pair counted twice
    sizes = one_hot.sum(0)
    return sums / (sizes * (sizes - 1) / 2)


class BoxClusteringEnv(SwarmEnv):
    """Box clustering with N agents and ``M = num_boxes`` boxes of ``C = num_clusters`` clusters.

    Extra attributes: ``num_boxes``, ``num_clusters``, ``box_radius`` (world units), ``box_clusters [M]``,
    ``box_positions [B, M, 2]``, ``box_velocities [B, M, 2]``.
    """

    name = "box_clustering"
    config_class = BoxClusteringConfig
    config: BoxClusteringConfig
    is_hetero = True
    agent_type = AGENT
    success_name = "clustered"
    metric_names = ("cluster_distance", "max_cluster_distance", "velocity_penalty")

    def __init__(self, config: BoxClusteringConfig | None = None, **options: Any) -> None:
        super().__init__(config, **options)
        cfg = self.config
        B, M = self.num_envs, cfg.num_boxes
        self.num_boxes: int = M
        self.num_clusters: int = cfg.num_clusters
        self.box_radius: float = float(cfg.default_box_radius if cfg.box_radius is None else cfg.box_radius)
        self.box_clusters = torch.arange(M, device=self.device) % self.num_clusters
        self.box_positions = torch.zeros(B, M, 2, device=self.device, dtype=self.dtype)
        self.box_velocities = torch.zeros_like(self.box_positions)
        self._moved_from = self.positions  # the agents' positions before this step's move
        self._n_box_nodes = torch.full((B,), M, dtype=torch.int64, device=self.device)
        self._box_one_hot = torch.nn.functional.one_hot(self.box_clusters, self.num_clusters).to(self.dtype)

    @property
    def node_feature_size(self) -> int:
        """Columns of the node features (agents and boxes): 1 + C (+2 positions) (+2 velocities)."""
        return super().node_feature_size + self.num_clusters

    @property
    def node_feature_sizes(self) -> dict[str, int]:
        return {AGENT: self.node_feature_size, BOX: self.node_feature_size}

    @property
    def edge_feature_sizes(self) -> dict[EdgeType, int]:
        return {AGENT_TO_AGENT: self.edge_feature_size, BOX_TO_AGENT: self.edge_feature_size}

    @property
    def node_flag_columns(self) -> int:
        """Node feature columns after the constant 1 that are 0/1 flags: the cluster one-hot (the adapters' bounds)."""
        return self.num_clusters

    # ------------------------------------------------------------------ task hooks
    def task_reset(self, mask: Tensor) -> None:
        B, M = self.num_envs, self.num_boxes
        if self.start_mode == "circle":
            pos = circle_positions(
                M, self.world_size, 0.25 * self.world_size, self.device, self.dtype, angle_offset=math.pi / M
            ).expand(B, M, 2)
        else:
            pos = uniform_positions(
                (B, M), self.world_size, self.config.spawn_margin, self._generator, self.device, self.dtype
            )
        m = mask[:, None, None]
        self.box_positions = torch.where(m, pos, self.box_positions)
        self.box_velocities = torch.where(m, torch.zeros_like(self.box_velocities), self.box_velocities)
        if self.config.near_box_start > 0 and self.start_mode == "random":
            self._start_near_boxes(mask)

    def _start_near_boxes(self, mask: Tensor) -> None:
        """``near_box_start``: move a random subset of each reset world's agents into random boxes (uniform
        in the box's disc), the easier starts of a curriculum (``mask [B]``: the worlds being reset)."""
        B, N, M = self.num_envs, self.num_agents, self.num_boxes
        g, dev, dt = self._generator, self.device, self.dtype
        chosen = torch.rand(B, N, generator=g, device=dev, dtype=dt) < self.config.near_box_start  # [B, N]
        box = torch.randint(M, (B, N), generator=g, device=dev)
        angle = 2 * math.pi * torch.rand(B, N, generator=g, device=dev, dtype=dt)
        radius = self.box_radius * torch.rand(B, N, generator=g, device=dev, dtype=dt).sqrt()  # uniform in the disc
        offset = torch.stack([angle.cos(), angle.sin()], -1) * radius[..., None]
        centre = torch.gather(self.box_positions, 1, box[..., None].expand(B, N, 2))
        near = wrap(centre + offset, self.world_size, self.torus)
        self.positions = torch.where((mask[:, None] & chosen)[..., None], near, self.positions)

    def task_pre_move(self) -> None:
        self._moved_from = self.positions

    def task_outcome(self, actions: Tensor) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        displacements = minimum_image(self.positions - self._moved_from, self.world_size, self.torus)
        offsets = self._source_planes(self.box_positions)[0]  # box - agent [B, N, M, 2]
        parts = agent_pushes(offsets, displacements, self.box_radius)  # [B, N, M, 2]
        total = parts.sum(1)
        push = clip_push(total, self.max_speed)
        old = self.box_positions
        before = self.cluster_distances().sum(-1) if self.config.progress_coef > 0 else None
        self.box_positions = wrap(old + push, self.world_size, self.torus)
        # the actual displacement (a bordered world clips it at the walls)
        self.box_velocities = minimum_image(self.box_positions - old, self.world_size, self.torus) / self.max_speed
        per_cluster = self.cluster_distances()
        distance = per_cluster.sum(-1)
        vp = velocity_penalty(actions)
        reward = -(self.velocity_coef * vp + self.config.distance_coef * distance)
        if self.config.behind_coef > 0:
            gained = self._push_point_distance(self._moved_from, old) - self._push_point_distance(
                self.positions, self.box_positions
            )  # [B, N]
            reward = reward + self.config.behind_coef * gained.mean(-1)
        near = None
        if self.config.approach_coef > 0:
            near = vector_norm(self._source_planes(self.box_positions)[0]).amin(-1) / self.world_size  # [B, N]
            reward = reward - self.config.approach_coef * near.mean(-1)
        if before is not None:
            reward = reward + self.config.progress_coef * (before - distance)
        info = {"cluster_distance": distance, "max_cluster_distance": per_cluster.amax(-1), "velocity_penalty": vp}
        if self.config.agent_rewards:
            info["agent_reward"] = self._agent_rewards(actions, old, parts, total, distance, near)
            if self.config.behind_coef > 0:
                info["agent_reward"] = info["agent_reward"] + self.config.behind_coef * gained
        return reward, torch.zeros_like(distance, dtype=torch.bool), info

    def _agent_rewards(
        self, actions: Tensor, old: Tensor, parts: Tensor, total: Tensor, distance: Tensor, near: Tensor | None
    ) -> Tensor:
        """``[B, N]`` per-agent rewards (``agent_rewards``, module docstring): the shared reward's terms with
        each agent's own action and nearest box, and the progress term as a difference reward.

        ``old [B, M, 2]``: box positions before the push; ``parts [B, N, M, 2]``: each agent's push;
        ``total [B, M, 2]``: their sum (before the clip); ``distance [B]``: ``D`` after the push;
        ``near [B, N]`` (or None when ``approach_coef = 0``): each agent's nearest box / W.
        """
        cfg = self.config
        own = (actions * actions).sum(-1)  # [B, N]
        reward = -(self.velocity_coef * own + cfg.distance_coef * distance[:, None])
        if near is not None:
            reward = reward - cfg.approach_coef * near
        if cfg.progress_coef > 0:
            B, N, M = parts.shape[:3]
            without = clip_push(total[:, None] - parts, self.max_speed)  # [B, N, M, 2]: agent i pushed nothing
            moved = wrap(old[:, None] + without, self.world_size, self.torus).reshape(B * N, M, 2)
            d = pairwise_distances(moved, self.world_size, self.torus) / self.world_size
            alone = cluster_mean_distances(d, self.box_clusters, self.num_clusters).sum(-1).view(B, N)
            reward = reward + cfg.progress_coef * (alone - distance[:, None])
        return reward

    def _push_point_distance(self, agents: Tensor, boxes: Tensor) -> Tensor:
        """``[B, N]`` distance / W from each agent (``agents [B, N, 2]``) to the nearest push point of the
        boxes ``boxes [B, M, 2]`` (:func:`push_points`, half a box radius behind the centre)."""
        points = push_points(
            boxes, self.box_clusters, self.num_clusters, 0.5 * self.box_radius, self.world_size, self.torus
        )
        d = vector_norm(minimum_image(points[:, None] - agents[:, :, None], self.world_size, self.torus))
        return d.amin(-1) / self.world_size

    def cluster_distances(self) -> Tensor:
        """``[B, C]`` mean pairwise distance of each cluster's boxes now, units of W."""
        d = pairwise_distances(self.box_positions, self.world_size, self.torus) / self.world_size
        return cluster_mean_distances(d, self.box_clusters, self.num_clusters)

    def episode_success(self, info: dict[str, Any]) -> Tensor:
        """Every cluster's mean pairwise box distance ``<= success_distance`` (units of W)."""
        return info["max_cluster_distance"] <= self.config.success_distance

    def task_positions(self) -> dict[str, Tensor]:
        return {BOX: self.box_positions}

    def task_body_groups(self) -> dict[str, Tensor]:
        """Each box's cluster ``{"box": [M]}`` (:mod:`swarm.render` draws one colour per cluster)."""
        return {BOX: self.box_clusters}

    def task_state(self) -> dict[str, Tensor]:
        return {"box_positions": self.box_positions, "box_velocities": self.box_velocities}

    def task_state_shapes(self) -> dict[str, tuple[int, ...]]:
        shape = (self.num_envs, self.num_boxes, 2)
        return {"box_positions": shape, "box_velocities": shape}

    def load_task_state(self, values: dict[str, Tensor]) -> None:
        self.box_positions = values["box_positions"].to(self.dtype)
        self.box_velocities = values["box_velocities"].to(self.dtype)

    def set_task_state(
        self, box_positions: Tensor | None = None, box_velocities: Tensor | None = None, **rest: Tensor
    ) -> None:
        """Box state: ``box_positions [B, M, 2]`` (wrapped/clipped into the world), ``box_velocities [B, M, 2]``."""
        super().set_task_state(**rest)
        shape = (self.num_envs, self.num_boxes, 2)
        if box_positions is not None:
            self.box_positions = wrap(
                self._state_tensor("box_positions", box_positions, shape), self.world_size, self.torus
            )
        if box_velocities is not None:
            self.box_velocities = self._state_tensor("box_velocities", box_velocities, shape)

    # ------------------------------------------------------------------ observation
    def _nodes(self, one_hot: Tensor, positions: Tensor, velocities: Tensor) -> Tensor:
        """``[B K, 1 + C (+2) (+2)]`` node features of K bodies per world (``one_hot [B K, C]``)."""
        cols = [torch.ones(one_hot.shape[0], 1, device=self.device, dtype=self.dtype), one_hot]
        if self.config.obs_positions:
            cols.append(positions.reshape(-1, 2) / self.world_size)
        if self.config.obs_velocity:
            cols.append(velocities.reshape(-1, 2))
        return torch.cat(cols, dim=1)

    def observe(self) -> HeteroGraphsTuple:
        B, N, C = self.num_envs, self.num_agents, self.num_clusters
        s, r, n, f = self._agent_edges()
        bs, br, bn, bf = self._bipartite(self.box_positions)
        agent_nodes = self._nodes(self.positions.new_zeros(B * N, C), self.positions, self.velocities)
        box_nodes = self._nodes(self._box_one_hot.repeat(B, 1), self.box_positions, self.box_velocities)
        graph: HeteroGraphsTuple = self._graph(
            HeteroGraphsTuple,
            nodes={AGENT: agent_nodes, BOX: box_nodes},
            n_node={AGENT: self._n_agent_nodes, BOX: self._n_box_nodes},
            edges={AGENT_TO_AGENT: f, BOX_TO_AGENT: bf},
            senders={AGENT_TO_AGENT: s, BOX_TO_AGENT: bs},
            receivers={AGENT_TO_AGENT: r, BOX_TO_AGENT: br},
            n_edge={AGENT_TO_AGENT: n, BOX_TO_AGENT: bn},
            globals=None,
        )
        return graph
