"""Gymnasium adapter: one swarm world as a ``gymnasium.Env`` with ``spaces.Graph`` observations.

Registered on ``import swarm`` (entry point strings, so this module is only imported by ``gymnasium.make``):

==========================  ===============================================================
id                          env
==========================  ===============================================================
``swarm/Rendezvous-v0``     ``swarm.make("rendezvous", num_agents=10)`` (W = 12, 24 steps)
``swarm/Dispersion-v0``     ``swarm.make("dispersion", num_agents=10)``
``swarm/Pursuit-v0``        ``swarm.make("pursuit", num_agents=10)`` (1 voronoi evader, W = 100, 1024 steps)
``swarm/MultiPursuit-v0``   ``swarm.make("pursuit", num_agents=50, num_evaders=5)``
``swarm/BoxClustering-v0``  ``swarm.make("box_clustering", num_agents=10)`` (6 boxes, 2 clusters, 200 steps)
==========================  ===============================================================

Keyword arguments of ``gymnasium.make`` go to :class:`SwarmGymEnv` and from there to :func:`swarm.make`
(e.g. ``gymnasium.make("swarm/Rendezvous-v0", num_agents=20, culling="knn", k=5)``).

Spaces
======
- action: ``Box(-1, 1, (N, 2), float32)``: row ``i`` is agent ``i``'s velocity / max speed.
- observation: ``spaces.Graph(node_space=Box(...), edge_space=Box(...))``; observations are
  ``spaces.GraphInstance(nodes [n, Fn] float32, edges [e, Fe] float32, edge_links [e, 2] int64)``.
  ``edge_links[k] = (sender, receiver)``: the receiver observes the sender, as in the batched env.

  * rendezvous / dispersion: nodes are the N agents with the batched env's node features
    (``1``, [position / W], [velocity / max speed]); edges are its agent -> agent edges with
    features ``(dx, dy, d) / W`` (``(dx, dy) = p_sender - p_receiver``, minimum image).
  * heterogeneous graphs (pursuit): flattened into one graph. The node types follow one another in
    the graph's order (pursuit: nodes ``0 .. N-1`` are the agents, ``N .. N+M-1`` the evaders); node
    features are a one-hot node type, then the batched env's columns (pursuit:
    ``[is_agent, is_evader, *features]``). Edges: the edge types in the graph's order, each with a
    one-hot edge type in front (pursuit: agent -> agent, then evader -> agent edges, with features
    ``[is_agent_to_agent, is_evader_to_agent, dx, dy, d]``).

Episodes: ``step`` returns the observation the episode ended in (the batched env resets the world
at once; call ``reset()`` after ``terminated or truncated`` as usual). ``info`` holds the task metrics
as Python numbers (see the task docs), ``reset(options={"start": "circle"})`` picks the start mode,
``reset(seed=s)`` reseeds the env's torch generator. ``render_mode="rgb_array"`` draws the world
with :mod:`swarm.render`.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

from graphblocks import GraphsTuple, get_graph

from .env import SwarmEnv
from .errors import ActionError
from .registry import make

__all__ = ["SwarmGymEnv", "graph_instance", "graph_space", "world_arrays"]


def _feature_bounds(env: SwarmEnv) -> tuple[list[float], list[float]]:
    """Per-column bounds of the batched env's node features (shared by agents and evaders)."""
    vmax = max(1.0, float(getattr(env.config, "evader_speed_ratio", 1.0)))
    flags = int(getattr(env, "node_flag_columns", 0))  # 0/1 columns after the constant (box clusters)
    low, high = [0.0] * (1 + flags), [1.0] * (1 + flags)  # the constant 1, then the flags
    if env.config.obs_positions:
        low += [0.0, 0.0]
        high += [1.0, 1.0]
    if env.config.obs_velocity:
        low += [-vmax, -vmax]
        high += [vmax, vmax]
    return low, high


def _edge_bounds(env: SwarmEnv) -> tuple[list[float], list[float]]:
    half = 0.5 if env.torus else 1.0
    return [-half, -half, 0.0], [half, half, math.sqrt(2.0) * half]


def graph_space(env: SwarmEnv) -> spaces.Graph:
    """The ``spaces.Graph`` of one world's observation of the batched ``env`` (see the module docstring)."""
    nlow, nhigh = _feature_bounds(env)
    elow, ehigh = _edge_bounds(env)
    if env.is_hetero:  # one-hot type columns in front (world_arrays)
        hetero: Any = env  # a hetero env gives its per-type sizes (PursuitEnv.node_feature_sizes)
        nt, et = len(hetero.node_feature_sizes), len(hetero.edge_feature_sizes)
        nlow, nhigh = [0.0] * nt + nlow, [1.0] * nt + nhigh
        elow, ehigh = [0.0] * et + elow, [1.0] * et + ehigh
    node_space = spaces.Box(np.array(nlow, np.float32), np.array(nhigh, np.float32), dtype=np.float32)
    edge_space = spaces.Box(np.array(elow, np.float32), np.array(ehigh, np.float32), dtype=np.float32)
    return spaces.Graph(node_space=node_space, edge_space=edge_space)


def world_arrays(obs: Any, world: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World ``world`` of a batched observation as ``(nodes [n, Fn], edges [e, Fe], edge_links [e, 2])`` numpy arrays.

    Homogeneous graphs keep their features; heterogeneous graphs are flattened (node types in the
    graph's order, one-hot type columns in front; see the module docstring). Node indices in
    ``edge_links`` are local to the world.
    """
    g = get_graph(obs, world)  # local edge indices
    if isinstance(g, GraphsTuple):
        nodes, edges = _present(g.nodes, "nodes"), _present(g.edges, "edges")
        links = torch.stack([g.senders, g.receivers], dim=1)
    else:
        # Node types stacked in the graph's order (agents first), each shifted past the types before it.
        node_types, edge_types = g.node_types, g.edge_types
        counts = [int(g.n_node[t].sum()) for t in node_types]
        shift = dict(zip(node_types, np.cumsum([0] + counts[:-1]).tolist()))
        typed_nodes = [_present(g.nodes.get(t), f"nodes[{t!r}]") for t in node_types]
        typed_edges = [_present(g.edges.get(et), f"edges[{et}]") for et in edge_types]
        nodes = torch.cat(
            [torch.cat([_one_hot(x.shape[0], k, len(node_types), x), x], 1) for k, x in enumerate(typed_nodes)]
        )
        edges = torch.cat(
            [torch.cat([_one_hot(e.shape[0], k, len(edge_types), e), e], 1) for k, e in enumerate(typed_edges)]
        )
        links = torch.cat(
            [torch.stack([g.senders[et] + shift[et.src], g.receivers[et] + shift[et.dst]], 1) for et in edge_types]
        )
    return (
        nodes.detach().cpu().numpy().astype(np.float32),
        edges.detach().cpu().numpy().astype(np.float32),
        links.cpu().numpy().astype(np.int64),
    )


def _present(features: Optional[torch.Tensor], field: str) -> torch.Tensor:
    if features is None:
        raise ValueError(f"{field}: world_arrays needs the observation's features, got None")
    return features


def _one_hot(rows: int, k: int, size: int, like: torch.Tensor) -> torch.Tensor:
    """``[rows, size]`` rows of the one-hot vector of ``k``, in ``like``'s dtype and device."""
    out = torch.zeros(rows, size, dtype=like.dtype, device=like.device)
    out[:, k] = 1
    return out


def graph_instance(obs: Any, world: int = 0) -> spaces.GraphInstance:
    """World ``world`` of a batched observation as a ``spaces.GraphInstance`` (see :func:`world_arrays`)."""
    return spaces.GraphInstance(*world_arrays(obs, world))


def final_positions(info: dict[str, Any]) -> dict[str, torch.Tensor]:
    """The ``final_*_positions`` entries of a step's ``info`` (the state :func:`swarm.render.render_frame` draws)."""
    return {k: v for k, v in info.items() if k.startswith("final_") and k.endswith("_positions")}


def _scalar(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.item()
    return value


class SwarmGymEnv(gymnasium.Env):
    """One world of a swarm task as a ``gymnasium.Env`` (``spaces.Graph`` observations, ``Box (N, 2)`` actions).

    ``SwarmGymEnv(task="rendezvous", num_agents=10, render_mode=None, **options)``: ``options``
    go to :func:`swarm.make` (``num_envs`` is always 1). Attribute ``swarm_env``: the batched env.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self, task: str = "rendezvous", num_agents: int = 10, render_mode: Optional[str] = None, **options: Any
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        options.pop("num_envs", None)
        self.swarm_env: SwarmEnv = make(task, num_envs=1, num_agents=num_agents, **options)
        self.task = task
        self.render_mode = render_mode
        self.num_agents = num_agents
        self.observation_space = graph_space(self.swarm_env)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(num_agents, 2), dtype=np.float32)
        self._obs: Any = None
        self._final_state: Optional[dict[str, torch.Tensor]] = None

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict[str, Any]] = None):
        super().reset(seed=seed)
        start = (options or {}).get("start", "random")
        self._obs = self.swarm_env.reset(seed=seed, start=start)
        return graph_instance(self._obs), {}

    def step(self, action: Any):
        if self._obs is None:
            raise RuntimeError("SwarmGymEnv.step called before reset()")
        a = torch.as_tensor(
            np.asarray(action, dtype=np.float32), dtype=self.swarm_env.dtype, device=self.swarm_env.device
        )
        if tuple(a.shape) != (self.num_agents, 2):
            raise ActionError(f"action: expected shape ({self.num_agents}, 2), got {tuple(a.shape)}")
        a = a.reshape(1, self.num_agents, 2)
        obs, reward, terminated, truncated, info = self.swarm_env.step(a)
        self._obs = obs
        shown = info.get("final_obs", obs)
        out_info = {
            k: _scalar(v[0])
            for k, v in info.items()
            if isinstance(v, torch.Tensor) and v.dim() == 1 and k != "final_mask"
        }
        if "final_positions" in info:
            self._final_state = final_positions(info)
        else:
            self._final_state = None
        return graph_instance(shown), float(reward[0]), bool(terminated[0]), bool(truncated[0]), out_info

    def render(self) -> Optional[np.ndarray]:
        if self.render_mode != "rgb_array":
            return None
        from .render import render_frame

        return render_frame(self.swarm_env, world=0, final_state=self._final_state)

    def close(self) -> None:
        self._obs = None
