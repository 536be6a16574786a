"""The batched environment base class :class:`SwarmEnv`.

One env object steps ``B = num_envs`` independent worlds of ``N = num_agents`` agents with tensor
ops only (no Python loop over worlds or agents). State tensors:

- ``positions [B, N, 2]`` agent positions (world units), ``velocities [B, N, 2]`` last clipped actions
  (velocity / max speed), ``elapsed [B]`` int64 steps taken in the current episode.

Dynamics ("direct"): ``p <- wrap(p + max_speed * clip(a, -1, 1))``; ``wrap`` is modulo W on a torus
and a clip to ``[0, W]`` in a bordered world. Agents are collisionless points.

Step and autoreset rule (gymnasium vector envs, "same-step" autoreset)
=====================================================================
``obs, reward, terminated, truncated, info = env.step(actions)``:

1. actions ``[B, N, 2]`` are checked (shape, floating dtype, the env's device, not requiring grad, finite:
   else :class:`ActionError`, raised before any state changed) and clipped;
2. the task moves its non-learning parts (pursuit: evaders move first, from the agents' last positions);
3. agents move; the task computes ``reward [B]``, ``terminated [B]`` (task success) and its metrics;
4. ``elapsed += 1``; ``truncated = (elapsed >= max_steps) & ~terminated`` (never both true);
5. ``info["episode_return"]``, ``info["episode_length"]`` ``[B]``: return and length of the
   episode so far, including this step (the final values for worlds that ended now);
6. if some world ended (``done = terminated | truncated``): ``info["final_obs"]`` is the observation
   of all B worlds *before* resetting, ``info["final_mask"] = done``, ``info["final_positions"]``
   ``[B, N, 2]`` the agent positions before resetting (and ``info["final_<type>_positions"]`` of the
   task's bodies, :meth:`SwarmEnv.task_positions`: pursuit ``final_evader_positions [B, M, 2]``); then
   every ended world is reset
   (fresh start of the same ``start`` mode as the last :meth:`reset`, drawn from the env's generator);
7. the returned ``obs`` is observed after the resets: rows of ended worlds already show the new episode.

Rewards, ``terminated``, ``truncated`` and the metrics in ``info`` always describe the transition
that just happened (the old episode for worlds that were reset).

Seeding: the env owns a ``torch.Generator``; ``reset(seed=s)`` reseeds it, so the same seed and the
same actions give the same trajectories (autoresets and evader randomness included).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Optional, Union

import torch
from torch import Tensor

from graphblocks import AnyGraph, GraphsTuple

from .config import START_MODES, SwarmConfig, build_config
from .culling import (
    bipartite_edges_from_distances,
    edge_features,
    full_edges,
    knn_edges_from_distances,
    knn_edges_from_neighbors,
    knn_neighbors,
    knn_uses_cell_list,
    radius_edges,
    radius_edges_from_distances,
    uses_cell_list,
)
from .errors import ActionError, ConfigError
from .geometry import (
    circle_positions,
    off_diagonal_view,
    pairwise_planes,
    relative_vectors,
    stack_columns,
    uniform_positions,
    vector_norm,
    wrap,
)

__all__ = ["EDGE_FEATURE_SIZE", "SwarmEnv"]

EDGE_FEATURE_SIZE = 3  # (dx, dy, d) / W


def _same_device(a: torch.device, b: torch.device) -> bool:
    """``cuda`` (the current CUDA device) and ``cuda:0`` are the same device when the current one is 0."""
    if a.type != b.type:
        return False
    if a.index is None or b.index is None:
        # torch's stub types device.index as int; it is None for a bare "cuda"
        current = torch.cuda.current_device() if a.type == "cuda" else 0  # type: ignore[unreachable]
        return (a.index if a.index is not None else current) == (b.index if b.index is not None else current)
    return a.index == b.index


class SwarmEnv:
    """Base class of the batched swarm environments (``B`` worlds x ``N`` agents).

    Tasks subclass it and override the task hooks (the last section of the class; docs/swarm.md,
    "Writing a new task"): :meth:`task_outcome` (required), :meth:`task_reset`, :meth:`task_pre_move`,
    :meth:`observe`, :attr:`metric_names`, :meth:`episode_success`, :meth:`task_positions` and the
    state hooks :meth:`task_state`, :meth:`task_state_shapes`, :meth:`load_task_state`,
    :meth:`set_task_state`. Public attributes: ``config``, ``num_envs``, ``num_agents``,
    ``action_size`` (2), ``max_steps``, ``world_size``, ``torus``, ``max_speed``, ``velocity_coef``
    (the velocity penalty coefficient in use), ``catch_radius`` (world units; ``None`` for tasks
    without catches), ``is_hetero``, ``agent_type``, ``device``, ``dtype``, ``positions [B, N, 2]``,
    ``velocities [B, N, 2]``, ``elapsed [B]``.
    """

    name: str = "swarm"
    config_class: type = SwarmConfig
    is_hetero: bool = False
    agent_type: Optional[str] = None
    action_size: int = 2
    catch_radius: Optional[float] = None
    #: The name evaluations give the task's success (``<name>_rate``; ``None`` with no :meth:`episode_success`).
    success_name: Optional[str] = None

    def __init__(self, config: Optional[SwarmConfig] = None, **options: Any) -> None:
        if config is None:
            config = build_config(self.config_class, self.name, options)
        elif options:
            raise ConfigError(f"{type(self).__name__}: pass either a config or options, not both")
        if not isinstance(config, self.config_class):
            raise ConfigError(f"config: expected a {self.config_class.__name__}, got {type(config).__name__}")
        self.config = config
        self.num_envs: int = config.num_envs
        self.num_agents: int = config.num_agents
        self.world_size: float = float(config.world_size)
        self.torus: bool = config.torus
        self.max_steps: int = config.max_steps
        self.max_speed: float = config.speed
        self.velocity_coef: float = float(
            config.default_velocity_coef if config.velocity_coef is None else config.velocity_coef
        )
        self.device = torch.device(config.device)
        self.dtype: torch.dtype = config.torch_dtype
        self._generator = torch.Generator(device=self.device)
        if config.seed is not None:
            self._generator.manual_seed(config.seed)
        else:
            self._generator.seed()
        B, N = self.num_envs, self.num_agents
        self.positions: Tensor = torch.zeros(B, N, 2, device=self.device, dtype=self.dtype)
        self.velocities: Tensor = torch.zeros_like(self.positions)
        self.elapsed: Tensor = torch.zeros(B, dtype=torch.int64, device=self.device)
        self._return = torch.zeros(B, device=self.device, dtype=self.dtype)
        self._start = "random"
        self._ready = False
        self._full_edges_cache: Optional[tuple[Tensor, Tensor, Tensor]] = None
        self._full_bipartite_cache: Optional[tuple[Tensor, Tensor, Tensor]] = None
        self._last_graph: Optional[AnyGraph] = None  # the last observation graph built (see _graph)
        # Per-state memo (see _memo): pairwise geometry computed once per step and shared by rewards,
        # metrics, culling and edge features.
        self._memo_store: dict[str, tuple[tuple[Tensor, ...], tuple[int, ...], Any]] = {}
        self._plane_buffers: Optional[tuple[Tensor, Tensor, Tensor]] = None
        self._n_agent_nodes = torch.full((B,), N, dtype=torch.int64, device=self.device)

    # ------------------------------------------------------------------ public API
    @property
    def node_feature_size(self) -> int:
        """Columns of the agent node features: 1 (+2 with ``obs_positions``) (+2 with ``obs_velocity``)."""
        return 1 + 2 * int(self.config.obs_positions) + 2 * int(self.config.obs_velocity)

    @property
    def edge_feature_size(self) -> int:
        """Columns of every edge type's features: 3, ``(dx, dy, d) / W``."""
        return EDGE_FEATURE_SIZE

    @property
    def start_mode(self) -> str:
        """The start mode of the last :meth:`reset`, used by the autoresets: ``"random"`` or ``"circle"``."""
        return self._start

    @property
    def generator(self) -> torch.Generator:
        """The env's random generator (reseeded by ``reset(seed=...)``)."""
        return self._generator

    def reset(self, seed: Optional[int] = None, start: str = "random") -> Union[GraphsTuple, Any]:
        """Reset all B worlds and return the observation graph of B graphs.

        ``seed``: reseed the env's generator (``None``: continue its stream). ``start``:
        ``"random"`` (uniform in ``[m W, (1-m) W]^2``, ``m = spawn_margin``) or ``"circle"`` (agents
        evenly spaced on a circle of diameter W/2 centred in the world, agent ``i`` at angle
        ``2 pi i / N``; deterministic). Later autoresets use the same ``start`` mode.
        """
        if start not in START_MODES:
            raise ConfigError(f"start: expected one of {START_MODES}, got {start!r}")
        if seed is not None:
            if not (isinstance(seed, int) and not isinstance(seed, bool)):
                raise ConfigError(f"seed: expected None or an int, got {seed!r}")
            self._generator.manual_seed(seed)
        self._start = start
        self._reset_worlds(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        self._ready = True
        return self.observe()

    def step(self, actions: Tensor) -> tuple[Any, Tensor, Tensor, Tensor, dict[str, Any]]:
        """Advance all worlds one step (see the module docstring for the order and the autoreset rule).

        ``actions [B, N, 2]`` float in ``[-1, 1]`` (clipped), or a dict of actions per acting node type
        ``{node_type: [B, n_type, 2]}`` with exactly the keys of :attr:`action_nodes` (``{"agent": ...}``;
        pursuit with ``evader_policy="external"`` also ``"evader": [B, M, 2]``). Returns ``obs`` (B graphs),
        ``reward [B]``, ``terminated [B]`` bool, ``truncated [B]`` bool and ``info`` (``[B]`` tensors,
        plus ``final_obs``/``final_mask`` when a world ended).
        """
        if not self._ready:
            raise RuntimeError(f"{type(self).__name__}.step called before reset()")
        a = self._split_actions(actions)
        self.task_pre_move()
        self.positions = wrap(self.positions + self.max_speed * a, self.world_size, self.torus)
        self.velocities = a
        reward, terminated, info = self.task_outcome(a)
        self.elapsed = self.elapsed + 1
        truncated = (self.elapsed >= self.max_steps) & ~terminated
        self._return = self._return + reward
        info["episode_return"] = self._return.clone()
        info["episode_length"] = self.elapsed.clone()
        done = terminated | truncated
        if bool(done.any()):
            info["final_obs"] = self.observe()
            info["final_mask"] = done
            info["final_positions"] = self.positions  # replaced, never written in place, by the reset
            for body, positions in self.task_positions().items():
                info[f"final_{body}_positions"] = positions
            self._reset_worlds(done)
        return self.observe(), reward, terminated, truncated, info

    def get_state(self) -> dict[str, Any]:
        """A copy of everything that determines the future steps, for :meth:`load_state`.

        Keys: ``"format"`` (1), ``"task"``, ``"num_envs"``, ``"num_agents"``, ``"start"`` (the start
        mode of autoresets), ``"ready"``, ``"generator"`` (the generator state), ``"positions"``,
        ``"velocities"``, ``"elapsed"`` (also the episode lengths so far), ``"episode_return"`` (the
        return accumulators); pursuit adds ``"evader_positions"``, ``"evader_headings"``,
        ``"evader_velocities"``, ``"evader_active"`` and ``"episode_catches"``. Tensors are clones
        (the dict can be kept, saved with ``torch.save`` and loaded into another env of the same config).
        Restoring it and giving the same actions reproduces the same steps bit for bit.
        """
        state: dict[str, Any] = {
            "format": 1,
            "task": self.name,
            "num_envs": self.num_envs,
            "num_agents": self.num_agents,
            "start": self._start,
            "ready": self._ready,
            "generator": self._generator.get_state(),
            "positions": self.positions.clone(),
            "velocities": self.velocities.clone(),
            "elapsed": self.elapsed.clone(),
            "episode_return": self._return.clone(),
        }
        state.update({k: v.clone() for k, v in self.task_state().items()})
        return state

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` exactly (raw tensors: nothing is wrapped or renormalized)."""
        if not isinstance(state, dict) or state.get("format") != 1:
            raise ConfigError("load_state: expected a dict from get_state() (format 1)")
        if state.get("task") != self.name:
            raise ConfigError(f"load_state: the state is of task {state.get('task')!r}, this env is {self.name!r}")
        if (state.get("num_envs"), state.get("num_agents")) != (self.num_envs, self.num_agents):
            raise ConfigError(
                f"load_state: the state has num_envs={state.get('num_envs')}, "
                f"num_agents={state.get('num_agents')}; this env has {self.num_envs}, {self.num_agents}"
            )
        if state["start"] not in START_MODES:
            raise ConfigError(f"load_state: start: expected one of {START_MODES}, got {state['start']!r}")
        B, N = self.num_envs, self.num_agents
        fields = {"positions": (B, N, 2), "velocities": (B, N, 2), "elapsed": (B,), "episode_return": (B,)}
        fields.update(self.task_state_shapes())
        missing = sorted(k for k in fields if k not in state)
        if missing:
            raise ConfigError(f"load_state: missing field(s) {missing}")
        values = {}
        for key, shape in fields.items():
            t = torch.as_tensor(state[key], device=self.device)
            if tuple(t.shape) != shape:
                raise ConfigError(f"load_state: {key}: expected shape {shape}, got {tuple(t.shape)}")
            values[key] = t.clone()
        # A generator state is a CPU byte tensor to set_state, wherever torch.load(map_location=...) put it.
        self._generator.set_state(state["generator"].cpu())
        self._start = state["start"]
        self.positions = values.pop("positions").to(self.dtype)
        self.velocities = values.pop("velocities").to(self.dtype)
        self.elapsed = values.pop("elapsed").to(torch.int64)
        self._return = values.pop("episode_return").to(self.dtype)
        self.load_task_state(values)
        self._ready = bool(state.get("ready", True))

    def set_state(
        self,
        state: Optional[dict[str, Any]] = None,
        /,
        *,
        positions: Optional[Tensor] = None,
        velocities: Optional[Tensor] = None,
        elapsed: Optional[Tensor] = None,
        **task_state: Tensor,
    ) -> None:
        """Overwrite the state: ``set_state(env.get_state())`` restores a saved state exactly
        (:meth:`load_state`); keywords build states by hand (tests and scripted evaluation).

        Keywords: ``positions [B, N, 2]`` (wrapped/clipped into the world), ``velocities [B, N, 2]``,
        ``elapsed [B]``; tasks accept more (pursuit: ``evader_positions [B, M, 2]``, ...). Fields not
        given keep their values (the generator and the return accumulators too).
        Marks the env ready to step.
        """
        if state is not None:
            if positions is not None or velocities is not None or elapsed is not None or task_state:
                raise ConfigError("set_state: pass either a state dict or keyword fields, not both")
            self.load_state(state)
            return
        B, N = self.num_envs, self.num_agents
        if positions is not None:
            self.positions = wrap(self._state_tensor("positions", positions, (B, N, 2)), self.world_size, self.torus)
        if velocities is not None:
            self.velocities = self._state_tensor("velocities", velocities, (B, N, 2))
        if elapsed is not None:
            e = torch.as_tensor(elapsed, device=self.device)
            if e.shape != (B,):
                raise ConfigError(f"elapsed: expected shape {(B,)}, got {tuple(e.shape)}")
            self.elapsed = e.to(torch.int64)
        self.set_task_state(**task_state)
        self._ready = True

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_envs={self.num_envs}, num_agents={self.num_agents}, "
            f"world_size={self.world_size}, torus={self.torus}, max_steps={self.max_steps})"
        )

    # ------------------------------------------------------------------ helpers for subclasses
    def _state_tensor(self, field: str, value: Any, shape: tuple[int, ...]) -> Tensor:
        t = torch.as_tensor(value, device=self.device, dtype=self.dtype)
        if tuple(t.shape) != shape:
            raise ConfigError(f"{field}: expected shape {shape}, got {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            raise ConfigError(f"{field}: expected finite values")
        return t.clone()

    def _split_actions(self, actions: Any) -> Tensor:
        """The checked, clipped agent actions ``[B, N, 2]`` of ``step``'s argument; the other acting node
        types' actions (a dict, :attr:`action_nodes`) go to :meth:`task_actions`. Everything is checked
        before the task sees any of it."""
        nodes = self.action_nodes
        agent = self.agent_type or "agent"
        if not isinstance(actions, Mapping):
            if len(nodes) > 1:
                shapes = ", ".join(f"{t!r}: [B, {n}, 2]" for t, n in nodes.items())
                raise ActionError(
                    f"actions: this env takes actions for the node types {sorted(nodes)}: pass a dict {{{shapes}}}"
                )
            return self._check_actions(actions)
        if set(actions) != set(nodes):
            raise ActionError(
                f"actions: expected a dict with the keys {sorted(nodes)} (the acting node types), "
                f"got {sorted(map(str, actions))}"
            )
        checked = {t: self._check_actions(actions[t], n, f"actions[{t!r}]") for t, n in nodes.items()}
        others = {t: a for t, a in checked.items() if t != agent}
        if others:
            self.task_actions(others)
        return checked[agent]

    def _check_actions(self, actions: Any, count: Optional[int] = None, field: str = "actions") -> Tensor:
        """``actions [B, count, 2]`` (``count``: default N), checked and clipped; errors name ``field``."""
        B, N = self.num_envs, self.num_agents if count is None else count
        what = "[num_envs, num_agents, 2]" if count is None else "[num_envs, nodes, 2]"
        if not isinstance(actions, Tensor):
            try:
                actions = torch.as_tensor(actions, device=self.device)
            except (TypeError, ValueError, RuntimeError):
                raise ActionError(
                    f"{field}: expected a float tensor of shape [B, N, 2] = {[B, N, 2]}, got {type(actions).__name__}"
                ) from None
        if tuple(actions.shape) != (B, N, 2):
            raise ActionError(f"{field}: expected shape {what} = {[B, N, 2]}, got {list(actions.shape)}")
        if not actions.is_floating_point():
            raise ActionError(f"{field}: expected a floating point dtype, got {actions.dtype}")
        if not _same_device(actions.device, self.device):
            raise ActionError(
                f"{field}: expected a tensor on the env's device {self.device}, got one on "
                f"{actions.device} (move it with .to(env.device))"
            )
        if actions.requires_grad:
            # The dynamics are not differentiable (in-place buffers, clipping): a graph through them
            # would fail halfway through the step, after the state moved.
            raise ActionError(
                f"{field}: expected a tensor that does not require grad "
                "(pass actions.detach(), or act under torch.no_grad())"
            )
        actions = actions.to(dtype=self.dtype)
        finite = torch.isfinite(actions)
        if not bool(finite.all()):
            where = (~finite).nonzero()[0].tolist()
            raise ActionError(
                f"{field}: expected finite values, got {actions[tuple(where)].item()} "
                f"(NaN or inf) at [world, agent, axis] = {where}"
            )
        return actions.clamp(-1.0, 1.0)

    def _start_positions(self, num: int, shape_b: int) -> Tensor:
        """``[B, num, 2]`` start positions for the current start mode."""
        if self._start == "circle":
            pts = circle_positions(num, self.world_size, 0.5 * self.world_size, self.device, self.dtype)
            return pts.expand(shape_b, num, 2).clone()
        return uniform_positions(
            (shape_b, num), self.world_size, self.config.spawn_margin, self._generator, self.device, self.dtype
        )

    def _reset_worlds(self, mask: Tensor) -> None:
        """Reset the worlds where ``mask [B]`` is True (fresh draws for all B, kept where masked)."""
        m = mask[:, None, None]
        new = self._start_positions(self.num_agents, self.num_envs)
        self.positions = torch.where(m, new, self.positions)
        self.velocities = torch.where(m, torch.zeros_like(self.velocities), self.velocities)
        self.elapsed = torch.where(mask, torch.zeros_like(self.elapsed), self.elapsed)
        self._return = torch.where(mask, torch.zeros_like(self._return), self._return)
        self.task_reset(mask)

    def _memo(self, key: str, inputs: tuple[Tensor, ...], compute: Any) -> Any:
        """``compute()``, cached while the ``inputs`` are the same tensor objects, unmodified.

        State tensors are replaced (never written in place) by ``step``, resets and ``set_state``;
        an in-place write by a user bumps the tensor's ``_version`` and also invalidates the entry.
        Cached values are shared: callers must not modify them in place.
        """
        versions = tuple(t._version for t in inputs)
        entry = self._memo_store.get(key)
        if entry is not None and entry[1] == versions and all(a is b for a, b in zip(entry[0], inputs)):
            return entry[2]
        value = compute()
        self._memo_store[key] = (inputs, versions, value)
        return value

    def _pair_planes(self) -> tuple[Tensor, Tensor, Tensor]:
        """Agent-agent ``(dx, dy, d)`` ``[B, N, N]`` planes (world units) of the current positions, memoized."""

        def compute() -> tuple[Tensor, Tensor, Tensor]:
            # The planes are internal (features and metrics are computed from them, never returned as
            # views), so the three [B, N, N] buffers are reused from state to state.
            if self._plane_buffers is None:
                B, N = self.num_envs, self.num_agents
                self._plane_buffers = (
                    self.positions.new_empty(B, N, N),
                    self.positions.new_empty(B, N, N),
                    self.positions.new_empty(B, N, N),
                )
            return pairwise_planes(self.positions, self.world_size, self.torus, out=self._plane_buffers)

        return self._memo("agent_pairs", (self.positions,), compute)

    def _agent_nodes(self) -> Tensor:
        """``[B N, F]`` agent node features: 1, [position / W], [velocity / max speed]."""
        B, N = self.num_envs, self.num_agents
        ones = torch.ones(B * N, 1, device=self.device, dtype=self.dtype)
        if not (self.config.obs_positions or self.config.obs_velocity):
            return ones
        cols = [ones]
        if self.config.obs_positions:
            cols.append(self.positions.reshape(B * N, 2) / self.world_size)
        if self.config.obs_velocity:
            cols.append(self.velocities.reshape(B * N, 2))
        return torch.cat(cols, dim=1)

    def _uses_pair_planes(self) -> bool:
        """Whether the observation builds the agent-agent ``[B, N, N]`` planes (no culling or a dense culling path)."""
        cfg, N = self.config, self.num_agents
        if cfg.culling == "radius":
            assert cfg.radius is not None  # SwarmConfig checks it is set with culling='radius'
            return not uses_cell_list(
                N, cfg.radius, self.world_size, self.torus, cfg.radius_method, cfg.cell_min_agents
            )
        if cfg.culling == "knn":
            return not knn_uses_cell_list(N, cfg.knn_method, cfg.cell_min_agents)
        return True

    def _knn(self, k: int) -> tuple[Tensor, Tensor]:
        """:func:`swarm.knn_neighbors` of the current positions (``index, distance [B, N, min(k, N-1)]``), memoized."""
        return self._memo(
            f"knn{k}", (self.positions,), lambda: knn_neighbors(self.positions, k, self.world_size, self.torus)
        )

    def _agent_edges(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Agent -> agent edges by the configured culling.

        Returns ``senders, receivers [E]``, ``n_edge [B]`` and features ``[E, 3]``.

        Features come from the memoized pairwise planes (the same numbers :func:`swarm.edge_features`
        gives, bit for bit), except on the cell-list paths, which never build the N^2 planes.
        """
        cfg = self.config
        N, W = self.num_agents, self.world_size
        # SwarmConfig checks that radius / k are set where culling uses them.
        radius, k = cfg.radius or 0.0, cfg.k or 0
        if not self._uses_pair_planes():
            flat = self.positions.reshape(-1, 2)
            if cfg.culling == "radius":
                s, r, n = radius_edges(self.positions, radius, W, self.torus, cfg.radius_method, cfg.cell_min_agents)
            else:
                s, r, n = knn_edges_from_neighbors(self._knn(k)[0])
            return s, r, n, edge_features(flat, flat, s, r, W, self.torus)
        dx, dy, d = self._pair_planes()
        if cfg.culling is None:
            if self._full_edges_cache is None:
                self._full_edges_cache = full_edges(self.num_envs, N, self.device)
            s, r, n = self._full_edges_cache
            if N < 2:
                return s, r, n, dx.new_empty(0, EDGE_FEATURE_SIZE)
            f = stack_columns([off_diagonal_view(dx), off_diagonal_view(dy), off_diagonal_view(d)])
            return s, r, n, f.div_(W)
        if cfg.culling == "radius":
            s, r, n = radius_edges_from_distances(d, radius)
        else:
            s, r, n = knn_edges_from_distances(d, k)
        idx = r * N + s % N  # row-major index of (world, receiver, sender) in the planes
        f = stack_columns([dx.reshape(-1)[idx], dy.reshape(-1)[idx], d.reshape(-1)[idx]])
        return s, r, n, f.div_(W)

    def _source_planes(self, src_positions: Tensor) -> tuple[Tensor, Tensor]:
        """Source -> agent ``v [B, N, M, 2]`` (``p_src - p_agent``, minimum image) and ``d [B, N, M]``, memoized."""

        def compute() -> tuple[Tensor, Tensor]:
            v = relative_vectors(
                src_positions[:, None, :, :], self.positions[:, :, None, :], self.world_size, self.torus
            )
            return v, vector_norm(v)

        return self._memo("source_pairs", (self.positions, src_positions), compute)

    def _bipartite(self, src_positions: Tensor, src_active: Optional[Tensor] = None, radius: Optional[float] = None):
        """Source -> agent edges by the configured culling, with features ``[E, 3]``.

        ``radius``: cull these edges by ``d < radius`` instead (whatever the configured culling)."""
        cfg = self.config
        v, d = self._source_planes(src_positions)
        B, N, M = d.shape
        feats = stack_columns([v[..., 0], v[..., 1], d])  # rows in (world, agent, source) order
        culling, cull_radius = (cfg.culling, cfg.radius) if radius is None else ("radius", radius)
        if culling is None and (src_active is None or bool(src_active.all())):
            if self._full_bipartite_cache is None:  # depends on the sizes only
                self._full_bipartite_cache = bipartite_edges_from_distances(d, None)
            s, r, n = self._full_bipartite_cache
            return s, r, n, feats.div_(self.world_size)
        s, r, n = bipartite_edges_from_distances(d, culling, radius=cull_radius, k=cfg.k, src_active=src_active)
        f = feats[r * M + s % M]
        return s, r, n, f.div_(self.world_size)

    def _homogeneous_observation(self) -> GraphsTuple:
        s, r, n, f = self._agent_edges()
        graph: GraphsTuple = self._graph(
            GraphsTuple,
            nodes=self._agent_nodes(),
            edges=f,
            senders=s,
            receivers=r,
            globals=None,
            n_node=self._n_agent_nodes,
            n_edge=n,
        )
        return graph

    def _graph(self, cls: type, **fields: Any) -> Any:
        """``cls(**fields)`` (a ``GraphsTuple`` or ``HeteroGraphsTuple``), built as ``replace`` of the last
        observation: where its index tensors are the same objects (the cached fully connected edges when
        nothing is culled), the new graph keeps what a model derived from the structure of the last one
        (``graph.cached``: regular and block layouts, counts), so the layouts are detected once, not every step."""
        last = self._last_graph
        graph: AnyGraph = last.replace(**fields) if last is not None and type(last) is cls else cls(**fields)
        self._last_graph = graph
        return graph

    # ------------------------------------------------------------------ task hooks
    # A task subclasses SwarmEnv and overrides these (docs/swarm.md, "Writing a new task"). Only
    # task_outcome is required; the others default to a task without state beyond the agents.
    # B = num_envs, N = num_agents; every tensor lives on ``self.device``.

    def task_reset(self, mask: Tensor) -> None:
        """Reset the task's own state in the worlds where ``mask [B]`` (bool) is True.

        Called by :meth:`reset` (all worlds) and by the autoreset of ``step`` (the ended worlds), after
        the agents' positions, velocities, ``elapsed`` and returns were reset. Random draws must come from
        ``self.generator``; the episode's start mode is :attr:`start_mode`.
        """

    @property
    def action_nodes(self) -> dict[str, int]:
        """The node types that take actions in ``step``, with their count per world.

        Default: the agents, ``{agent_type or "agent": N}``. Pursuit with ``evader_policy="external"``
        adds ``"evader": M``; ``step`` then needs a dict of actions with these keys.
        """
        return {self.agent_type or "agent": self.num_agents}

    def task_actions(self, actions: dict[str, Tensor]) -> None:
        """Take the checked, clipped actions ``{node_type: [B, n_type, 2]}`` of the acting node types other
        than the agents (:attr:`action_nodes`), before :meth:`task_pre_move` of the same step. Default: none."""
        raise ActionError(f"actions: {type(self).__name__} takes no actions for {sorted(actions)}")

    def task_pre_move(self) -> None:
        """Move the task's non-learning parts before the agents move (pursuit: the evaders).

        Sees the agents' positions of the last step (as ma_envs). Default: nothing moves.
        """

    def task_outcome(self, actions: Tensor) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """The outcome of the step, after the agents moved to ``self.positions``.

        ``actions [B, N, 2]``: the clipped actions of the step. Returns ``reward [B]`` (``self.dtype``),
        ``terminated [B]`` bool (the task ended the episode) and the task metrics ``{name: [B]}``, the
        keys of :attr:`metric_names` (``step`` adds them to ``info``).
        """
        raise NotImplementedError(f"{type(self).__name__} must implement task_outcome(actions)")

    @property
    def metric_names(self) -> tuple[str, ...]:
        """The keys of the ``[B]`` task metrics that ``step`` puts in ``info`` (those of :meth:`task_outcome`)."""
        return ()

    def episode_success(self, info: dict[str, Any]) -> Optional[Tensor]:
        """``[B]`` bool: whether each world's episode counts as a success if it ends at this step.

        ``info``: the dict ``step`` returned (its metrics describe the step just taken, also for worlds
        that were reset). ``None``: the task defines no success (the default). A task that defines one
        also names it (:attr:`success_name`). Evaluations read it at the step an episode ends (and the
        first step it holds: the time to success).
        """
        return None

    def task_positions(self) -> dict[str, Tensor]:
        """Positions ``[B, M, 2]`` of the task's non-agent bodies, by node type (pursuit: ``{"evader": ...}``).

        ``swarm.render`` draws them; when worlds end, ``step`` puts them into ``info`` as
        ``final_<type>_positions`` (their state before the autoreset). Default: no bodies.
        """
        return {}

    def observe(self) -> Any:
        """The observation graph of the current state (B graphs), without stepping.

        Default: a :class:`graphblocks.GraphsTuple` of the agents (node features of
        :attr:`node_feature_size` columns, agent -> agent edges by the configured culling). Tasks with
        other bodies override it (pursuit: a :class:`graphblocks.HeteroGraphsTuple`).
        """
        return self._homogeneous_observation()

    def task_state(self) -> dict[str, Tensor]:
        """The task's own state tensors for :meth:`get_state` (cloned there), by field name. Default: none."""
        return {}

    def task_state_shapes(self) -> dict[str, tuple[int, ...]]:
        """The shape of each :meth:`task_state` field (checked by :meth:`load_state`)."""
        return {}

    def load_task_state(self, values: dict[str, Tensor]) -> None:
        """Restore the :meth:`task_state` fields exactly (``values``: shape-checked clones on the env's device)."""

    def set_task_state(self, **fields: Tensor) -> None:
        """The task's keywords of :meth:`set_state` (pursuit: ``evader_positions``, ...).

        Overrides take their fields and pass the rest on (``super().set_task_state(**rest)``), which
        rejects unknown ones.
        """
        if fields:
            raise ConfigError(f"set_state: unknown state field(s) {sorted(fields)} for {self.name}")
