"""Pursuit (thesis 5.2.3 single evader, 5.2.4 multi evader): heterogeneous observation graphs.

State: agents as in :class:`swarm.env.SwarmEnv`, plus ``evader_positions [B, M, 2]``,
``evader_headings [B, M, 2]`` (linear policy), ``evader_velocities [B, M, 2]`` (last displacement /
the agents' max speed) and ``evader_active [B, M]`` bool.

Step order (as ma_envs): evaders move first, from the agents' positions of the last step, at
``evader_speed_ratio * max_speed`` (default 2x, always full speed, see :mod:`swarm.evaders`); then the
agents move; then catches are checked on the new positions: evader ``m`` is caught when an agent is at
``d < catch_radius`` (default 1 % of W single, 2 % multi).

- Single evader (``num_evaders = 1``): a catch ``terminated`` the episode.
  ``reward = -(c_v v_p + c_d d_p)``, ``d_p = min_i d_i / W`` (``distance_penalty="min"``, default: the
  thesis text and ma_envs) or ``mean_i d_i / W`` (``"mean"``: the thesis formula); with
  ``distance_clip = c`` the distances count as ``min(d_i, c) / c`` (ma_envs: ``-min(d_min, r_obs) / r_obs``).
- Multi evader (``num_evaders > 1``): ``reward = catches - c_v v_p`` (catches: evaders caught this
  step). Caught evaders respawn uniformly in ``[m W, (1-m) W]^2`` with a new heading (``respawn=True``,
  default) and the episode ends only at ``max_steps``; with ``respawn=False`` a caught evader leaves
  play (it stops, loses its edges, cannot be caught again) and the episode terminates once all are caught.

Observation: one :class:`graphblocks.HeteroGraphsTuple` of B graphs with node types ``"agent"``
(``[B N, F]``: 1, [position / W], [velocity / max speed]) and ``"evader"`` (``[B M, F]``, the same
columns; velocity / the agents' max speed, so a 2x evader at full speed has norm 2), and edge types
``EdgeType("agent", "agent")`` (culled as in rendezvous) and ``EdgeType("evader", "agent")`` (an agent
receives from the evaders it observes: all; within ``radius`` (``d < r``); or its ``min(k, M)``
nearest evaders for kNN, chosen among the evaders only; with ``evader_edge_radius = r_o`` set, those
within ``r_o`` whatever ``culling`` says, so that an agent farther than ``r_o`` from every evader learns
of one only through agent -> agent messages: after 2 hops from a neighbour that sees it, and so on).
Edge features ``(p_sender - p_receiver) / W`` (minimum image) and distance / W. Inactive evaders
(``respawn=False``) have no edges.

External evaders (``evader_policy = "external"``, for a learned evader team): ``step`` takes a dict
``{"agent": [B, N, 2], "evader": [B, M, 2]}`` (:attr:`PursuitEnv.action_nodes`); an evader moves by
``evader_speed * clip(a, -1, 1)`` per axis (so up to ``evader_speed_ratio`` times the agents' largest
step on each axis, like the agents' own ``max_speed * clip(a)``), first, from the agents' last positions;
caught evaders respawn or leave play as for scripted ones. The evader team's reward
``info["evader_reward"] [B]`` is zero-sum with the pursuers' task term, each team paying its own
velocity penalty: single evader ``c_d d_p - c_v v_e``; multi evader ``-catches - c_v v_e``, with
``v_e = mean_m |a_m|^2``. The observation then also has the edges an evader policy reads (also with
``evader_edges = True`` and a scripted evader): ``EdgeType("agent", "evader")`` (an evader receives
from the agents it observes, by the configured culling: all; ``d < radius``; its ``min(k, N)``
nearest agents) and, for ``M > 1``, ``EdgeType("evader", "evader")`` (as agent -> agent among the
evaders), features ``(p_sender - p_receiver) / W`` and distance / W. Edges of inactive evaders
(``respawn=False``) are dropped.

Start: ``"random"``: evaders uniform like the agents, random headings; ``"circle"``: a single evader at
the centre, several evenly on a circle of diameter W/4 (evader ``m`` at angle ``pi / M + 2 pi m / M``),
heading at angle ``pi / 4 + 2 pi m / M``: all fixed.

Info metrics ``[B]``: ``min_evader_distance`` (min over agents and active evaders, units of W; NaN
when no evader is active), ``mean_evader_distance`` (mean over agents and active evaders, units of W),
``caught`` (int64, evaders caught this step), ``episode_catches`` (int64, this episode so far, this
step included), ``velocity_penalty``, ``distance_penalty`` (single evader). Episode success
(``env.episode_success``, ``success_name = "capture"``): a catch within the episode.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import torch
from torch import Tensor

from graphblocks import EdgeType, HeteroGraphsTuple

from .config import PursuitConfig
from .culling import bipartite_edges_from_distances, full_edges, knn_edges_from_distances, radius_edges_from_distances
from .env import SwarmEnv
from .errors import ConfigError
from .evaders import linear_step, ridge_directions, voronoi_directions, voronoi_grid
from .geometry import circle_positions, minimum_image, pairwise_planes, stack_columns, uniform_positions, wrap
from .rewards import velocity_penalty

__all__ = ["AGENT", "AGENT_TO_AGENT", "AGENT_TO_EVADER", "EVADER", "EVADER_TO_AGENT", "EVADER_TO_EVADER", "PursuitEnv"]

AGENT = "agent"
EVADER = "evader"
AGENT_TO_AGENT = EdgeType(AGENT, AGENT)
EVADER_TO_AGENT = EdgeType(EVADER, AGENT)
AGENT_TO_EVADER = EdgeType(AGENT, EVADER)
EVADER_TO_EVADER = EdgeType(EVADER, EVADER)


class PursuitEnv(SwarmEnv):
    """Pursuit of ``M = num_evaders`` scripted evaders by N agents; observation ``HeteroGraphsTuple``.

    Extra attributes: ``num_evaders``, ``evader_speed``, ``catch_radius`` (world units), ``multi``,
    ``evader_positions [B, M, 2]``, ``evader_headings [B, M, 2]``, ``evader_velocities [B, M, 2]``,
    ``evader_active [B, M]``.
    """

    name = "pursuit"
    config_class = PursuitConfig
    config: PursuitConfig
    is_hetero = True
    agent_type = AGENT
    success_name = "capture"

    def __init__(self, config: PursuitConfig | None = None, **options: Any) -> None:
        super().__init__(config, **options)
        cfg = self.config
        B, M = self.num_envs, cfg.num_evaders
        self.num_evaders: int = M
        self.multi: bool = cfg.multi
        self.evader_speed: float = cfg.evader_speed
        self.catch_radius: float = float(cfg.default_catch_radius if cfg.catch_radius is None else cfg.catch_radius)
        self.evader_positions = torch.zeros(B, M, 2, device=self.device, dtype=self.dtype)
        self.evader_headings = torch.zeros_like(self.evader_positions)
        self.evader_headings[..., 0] = 1.0
        self.evader_velocities = torch.zeros_like(self.evader_positions)
        self.evader_active = torch.ones(B, M, dtype=torch.bool, device=self.device)
        self._catches = torch.zeros(B, dtype=torch.int64, device=self.device)
        self._grid_axis = (
            None if cfg.grid_points is None else voronoi_grid(cfg.grid_points, self.world_size, self.device, self.dtype)
        )
        self._n_evader_nodes = torch.full((B,), M, dtype=torch.int64, device=self.device)
        self.external: bool = cfg.external
        self._evader_actions = torch.zeros(B, M, 2, device=self.device, dtype=self.dtype)
        self._full_evader_edges: Optional[tuple[Tensor, Tensor, Tensor]] = None

    @property
    def action_nodes(self) -> dict[str, int]:
        """``{"agent": N}``, and ``"evader": M`` with ``evader_policy="external"`` (``step`` then takes a dict)."""
        return {AGENT: self.num_agents, EVADER: self.num_evaders} if self.external else {AGENT: self.num_agents}

    def task_actions(self, actions: dict[str, Tensor]) -> None:
        """The external evaders' clipped actions ``[B, M, 2]`` of this step."""
        self._evader_actions = actions[EVADER]

    @property
    def node_feature_sizes(self) -> dict[str, int]:
        """Columns of the node features per node type (the same for agents and evaders)."""
        return {AGENT: self.node_feature_size, EVADER: self.node_feature_size}

    @property
    def edge_feature_sizes(self) -> dict[EdgeType, int]:
        """Columns of the edge features per edge type (3 each)."""
        return {et: self.edge_feature_size for et in self._edge_types()}

    def _edge_types(self) -> tuple[EdgeType, ...]:
        """The observation's edge types: agent -> agent, evader -> agent; with evader edges also
        agent -> evader and (M > 1) evader -> evader."""
        if not self.config.observes_evaders:
            return (AGENT_TO_AGENT, EVADER_TO_AGENT)
        extra = (AGENT_TO_EVADER, EVADER_TO_EVADER) if self.num_evaders > 1 else (AGENT_TO_EVADER,)
        return (AGENT_TO_AGENT, EVADER_TO_AGENT, *extra)

    # ------------------------------------------------------------------ evaders
    def _random_headings(self, shape: tuple[int, int]) -> Tensor:
        angle = 2.0 * math.pi * torch.rand(*shape, generator=self._generator, device=self.device, dtype=self.dtype)
        return torch.stack([torch.cos(angle), torch.sin(angle)], dim=-1)

    def _spawn(self) -> tuple[Tensor, Tensor]:
        """Fresh evader positions and headings ``[B, M, 2]`` (random draws for all worlds)."""
        B, M = self.num_envs, self.num_evaders
        pos = uniform_positions(
            (B, M), self.world_size, self.config.spawn_margin, self._generator, self.device, self.dtype
        )
        return pos, self._random_headings((B, M))

    def task_reset(self, mask: Tensor) -> None:
        B, M = self.num_envs, self.num_evaders
        if self.start_mode == "circle":
            if M == 1:
                pos = torch.full((1, 2), 0.5 * self.world_size, device=self.device, dtype=self.dtype)
            else:
                pos = circle_positions(
                    M, self.world_size, 0.25 * self.world_size, self.device, self.dtype, angle_offset=math.pi / M
                )
            angle = math.pi / 4 + 2.0 * math.pi * torch.arange(M, device=self.device, dtype=self.dtype) / M
            head = torch.stack([torch.cos(angle), torch.sin(angle)], dim=-1)
            pos, head = pos.expand(B, M, 2), head.expand(B, M, 2)
        else:
            pos, head = self._spawn()
        m = mask[:, None, None]
        self.evader_positions = torch.where(m, pos, self.evader_positions)
        self.evader_headings = torch.where(m, head, self.evader_headings)
        self.evader_velocities = torch.where(m, torch.zeros_like(self.evader_velocities), self.evader_velocities)
        self.evader_active = torch.where(mask[:, None], torch.ones_like(self.evader_active), self.evader_active)
        self._catches = torch.where(mask, torch.zeros_like(self._catches), self._catches)

    def task_pre_move(self) -> None:
        cfg = self.config
        old = self.evader_positions
        if self.evader_speed == 0:
            self.evader_velocities = torch.zeros_like(old)
            return
        if cfg.evader_policy == "external":
            u = self._evader_actions
            new = wrap(old + self.evader_speed * u, self.world_size, self.torus)
            length = u.norm(dim=-1, keepdim=True)
            head = torch.where(length > 0, u / length.clamp(min=1e-12), self.evader_headings)
        elif cfg.evader_policy == "linear":
            new, head = linear_step(old, self.evader_headings, self.evader_speed, self.world_size, self.torus)
        elif cfg.evader_policy == "ridge":
            radius = math.inf if cfg.evader_obs_radius is None else cfg.evader_obs_radius
            u = ridge_directions(old, self.positions, self.world_size, self.torus, radius, cfg.evader_max_visible)
            new = wrap(old + self.evader_speed * u, self.world_size, self.torus)
            head = torch.where((u != 0).any(-1, keepdim=True), u, self.evader_headings)
        else:
            # the evader -> agent vectors of the last observation (memoized): v [B, N, M, 2] = evader - agent
            agent_offsets = -self._source_planes(old)[0].transpose(1, 2)
            offset = voronoi_directions(
                old,
                self.positions,
                self.world_size,
                self.torus,
                grid=cfg.grid_points,
                axis=self._grid_axis,
                agent_offsets=agent_offsets,
                compiled=cfg.compile_evader,
            )
            length = offset.norm(dim=-1, keepdim=True)
            step = offset * (torch.clamp(length, max=self.evader_speed) / length.clamp(min=1e-12))
            new = wrap(old + step, self.world_size, self.torus)
            head = torch.where(length > 0, offset / length.clamp(min=1e-12), self.evader_headings)
        active = self.evader_active[..., None]
        new = torch.where(active, new, old)
        self.evader_headings = torch.where(active, head, self.evader_headings)
        disp = torch.where(active, new - old, torch.zeros_like(old))
        disp = minimum_image(disp, self.world_size, self.torus)
        self.evader_velocities = disp / self.max_speed
        self.evader_positions = new

    def task_outcome(self, actions: Tensor) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        cfg = self.config
        d = self._source_planes(self.evader_positions)[1]  # [B, N, M], as evader_distances; memoized for the edges
        active = self.evader_active  # [B, M]
        d_active = d.masked_fill(~active[:, None, :], float("inf"))
        closest = d_active.amin(dim=1)  # [B, M] nearest agent per evader
        caught = active & (closest < self.catch_radius)  # [B, M]
        n_caught = caught.sum(-1)
        vp = velocity_penalty(actions)
        any_active = active.any(-1)
        min_d = torch.where(any_active, closest.amin(-1) / self.world_size, torch.full_like(vp, float("nan")))
        n_active = (active.sum(-1) * self.num_agents).clamp(min=1)
        mean_d = torch.where(
            any_active,
            (d * active[:, None, :]).sum(dim=(1, 2)) / n_active / self.world_size,
            torch.full_like(vp, float("nan")),
        )
        info: dict[str, Any] = {
            "min_evader_distance": min_d,
            "mean_evader_distance": mean_d,
            "caught": n_caught,
            "velocity_penalty": vp,
        }
        if not self.multi:
            if cfg.distance_clip is None:
                dp = min_d if cfg.distance_penalty == "min" else mean_d
            else:  # ma_envs: min(d, c) / c (one evader, always active)
                c = cfg.distance_clip
                clipped = (
                    closest.amin(-1).clamp(max=c) if cfg.distance_penalty == "min" else d.clamp(max=c).mean((1, 2))
                )
                dp = clipped / c
            reward = -(self.velocity_coef * vp + cfg.distance_coef * dp)
            terminated = n_caught > 0
            info["distance_penalty"] = dp
            if self.external:
                info["evader_reward"] = cfg.distance_coef * dp - self.velocity_coef * velocity_penalty(
                    self._evader_actions
                )
        else:
            reward = n_caught.to(self.dtype) - self.velocity_coef * vp
            if self.external:
                info["evader_reward"] = -n_caught.to(self.dtype) - self.velocity_coef * velocity_penalty(
                    self._evader_actions
                )
            if cfg.respawn:
                pos, head = self._spawn()
                respawned = caught[..., None]
                self.evader_positions = torch.where(respawned, pos, self.evader_positions)
                self.evader_headings = torch.where(respawned, head, self.evader_headings)
                self.evader_velocities = torch.where(
                    respawned, torch.zeros_like(self.evader_velocities), self.evader_velocities
                )
                terminated = torch.zeros_like(any_active)
            else:
                self.evader_active = active & ~caught
                terminated = ~self.evader_active.any(-1)
        self._catches = self._catches + n_caught
        info["episode_catches"] = self._catches.clone()
        return reward, terminated, info

    def task_state(self) -> dict[str, Tensor]:
        return {
            "evader_positions": self.evader_positions,
            "evader_headings": self.evader_headings,
            "evader_velocities": self.evader_velocities,
            "evader_active": self.evader_active,
            "episode_catches": self._catches,
        }

    def task_state_shapes(self) -> dict[str, tuple[int, ...]]:
        B, M = self.num_envs, self.num_evaders
        return {
            "evader_positions": (B, M, 2),
            "evader_headings": (B, M, 2),
            "evader_velocities": (B, M, 2),
            "evader_active": (B, M),
            "episode_catches": (B,),
        }

    def load_task_state(self, values: dict[str, Tensor]) -> None:
        self.evader_positions = values["evader_positions"].to(self.dtype)
        self.evader_headings = values["evader_headings"].to(self.dtype)
        self.evader_velocities = values["evader_velocities"].to(self.dtype)
        self.evader_active = values["evader_active"].to(torch.bool)
        self._catches = values["episode_catches"].to(torch.int64)

    def set_task_state(
        self,
        evader_positions: Tensor | None = None,
        evader_headings: Tensor | None = None,
        evader_active: Tensor | None = None,
        evader_velocities: Tensor | None = None,
        **rest: Tensor,
    ) -> None:
        """Pursuit state: ``evader_positions [B, M, 2]``, ``evader_headings [B, M, 2]``,
        ``evader_velocities [B, M, 2]`` (last displacement / the agents' max speed), ``evader_active [B, M]``."""
        super().set_task_state(**rest)
        B, M = self.num_envs, self.num_evaders
        if evader_velocities is not None:
            self.evader_velocities = self._state_tensor("evader_velocities", evader_velocities, (B, M, 2))
        if evader_positions is not None:
            self.evader_positions = wrap(
                self._state_tensor("evader_positions", evader_positions, (B, M, 2)), self.world_size, self.torus
            )
        if evader_headings is not None:
            h = self._state_tensor("evader_headings", evader_headings, (B, M, 2))
            self.evader_headings = h / h.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        if evader_active is not None:
            a = torch.as_tensor(evader_active, device=self.device)
            if a.shape != (B, M) or a.dtype != torch.bool:
                raise ConfigError(
                    f"evader_active: expected a bool tensor of shape {(B, M)}, got {a.dtype} {tuple(a.shape)}"
                )
            self.evader_active = a.clone()

    @property
    def metric_names(self) -> tuple[str, ...]:
        single = () if self.multi else ("distance_penalty",)
        team = ("evader_reward",) if self.external else ()
        return (
            "min_evader_distance",
            "mean_evader_distance",
            "caught",
            "velocity_penalty",
            *single,
            "episode_catches",
            *team,
        )

    def episode_success(self, info: dict[str, Any]) -> Tensor:
        """A catch within the episode (``info["episode_catches"] > 0``)."""
        return info["episode_catches"] > 0

    def task_positions(self) -> dict[str, Tensor]:
        return {EVADER: self.evader_positions}

    # ------------------------------------------------------------------ observation
    def _evader_nodes(self) -> Tensor:
        B, M = self.num_envs, self.num_evaders
        cols = [torch.ones(B * M, 1, device=self.device, dtype=self.dtype)]
        if self.config.obs_positions:
            cols.append(self.evader_positions.reshape(B * M, 2) / self.world_size)
        if self.config.obs_velocity:
            cols.append(self.evader_velocities.reshape(B * M, 2))
        return torch.cat(cols, dim=1)

    def _drop_inactive(
        self, s: Tensor, r: Tensor, keep: Tensor, per_world: int
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Edges ``s, r`` where ``keep [E]`` holds, their count per world (receivers ``per_world`` per world)."""
        s, r = s[keep], r[keep]
        return s, r, torch.bincount(r // per_world, minlength=self.num_envs), keep

    def _evader_edges(self) -> dict[EdgeType, tuple[Tensor, Tensor, Tensor, Tensor]]:
        """The edges into evader nodes: agent -> evader and (M > 1) evader -> evader, ``(s, r, n, f)`` each."""
        cfg = self.config
        B, N, M, W = self.num_envs, self.num_agents, self.num_evaders, self.world_size
        v, d = self._source_planes(self.evader_positions)  # [B, N, M, 2] evader - agent, [B, N, M]
        d_t = d.transpose(1, 2)  # [B, M, N]: receiver evader m, sender agent i
        s, r, n = bipartite_edges_from_distances(d_t, cfg.culling, radius=cfg.radius, k=cfg.k)
        feats = stack_columns([-v[..., 0].transpose(1, 2), -v[..., 1].transpose(1, 2), d_t])  # rows (b, m, i)
        active = self.evader_active.reshape(-1)
        all_active = bool(active.all())
        if not all_active:
            s, r, n, _ = self._drop_inactive(s, r, active[r], M)
        out = {AGENT_TO_EVADER: (s, r, n, feats[r * N + s % N].div_(W))}
        if M > 1:
            dx, dy, dd = pairwise_planes(self.evader_positions, W, self.torus)
            if cfg.culling is None:
                if self._full_evader_edges is None:
                    self._full_evader_edges = full_edges(B, M, self.device)
                s, r, n = self._full_evader_edges
            elif cfg.culling == "radius":
                s, r, n = radius_edges_from_distances(dd, cfg.radius or 0.0)
            else:
                s, r, n = knn_edges_from_distances(dd, cfg.k or 0)
            if not all_active:
                s, r, n, _ = self._drop_inactive(s, r, active[r] & active[s], M)
            idx = r * M + s % M
            f = stack_columns([dx.reshape(-1)[idx], dy.reshape(-1)[idx], dd.reshape(-1)[idx]]).div_(W)
            out[EVADER_TO_EVADER] = (s, r, n, f)
        return out

    def observe(self) -> HeteroGraphsTuple:
        s, r, n, f = self._agent_edges()
        es, er, en, ef = self._bipartite(self.evader_positions, self.evader_active, self.config.evader_edge_radius)
        edges = {AGENT_TO_AGENT: (s, r, n, f), EVADER_TO_AGENT: (es, er, en, ef)}
        if self.config.observes_evaders:
            edges.update(self._evader_edges())
        graph: HeteroGraphsTuple = self._graph(
            HeteroGraphsTuple,
            nodes={AGENT: self._agent_nodes(), EVADER: self._evader_nodes()},
            n_node={AGENT: self._n_agent_nodes, EVADER: self._n_evader_nodes},
            edges={et: e[3] for et, e in edges.items()},
            senders={et: e[0] for et, e in edges.items()},
            receivers={et: e[1] for et, e in edges.items()},
            n_edge={et: e[2] for et, e in edges.items()},
            globals=None,
        )
        return graph
