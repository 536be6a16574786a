"""PettingZoo adapter (optional extra): one swarm world as a ``pettingzoo.ParallelEnv``.

Needs ``pip install pettingzoo`` (or the ``torch-graphblocks[pettingzoo]`` extra); ``import swarm`` does not
import pettingzoo, and building :class:`SwarmParallelEnv` without it raises an ``ImportError`` saying so.

Agents ``"agent_0" .. "agent_{N-1}"`` act at the same time; ``action_space(agent)`` is
``Box(-1, 1, (2,), float32)`` (velocity / max speed). All agents share the swarm's reward and end
their episode together (then ``env.agents`` is empty; call ``reset()``).

Observations (``observation="local"``, default): agent ``i``'s local view, the star graph of what it
receives in the batched env's observation graph, as a ``spaces.GraphInstance``:

- node 0 is agent ``i`` itself, nodes ``1 .. k`` are the senders of its ``k`` in-edges (its observed
  neighbours, in the batched graph's edge order: agents, then evaders for pursuit);
- edge ``j`` links node ``j + 1`` -> node 0 (``edge_links[j] = (j + 1, 0)``) with the batched edge's
  features ``(dx, dy, d) / W`` (neighbour relative to agent ``i``);
- node and edge features are those of :mod:`swarm.gym_env` (pursuit: with one-hot type columns
  ``[is_agent, is_evader]`` / ``[is_agent_to_agent, is_evader_to_agent]`` in front).

This is exactly the information a one-hop GNN policy aggregates at agent ``i``, so decentralized
policies see what they would see in the batched env. ``observation="global"`` gives every agent the
whole world's graph instead (the gymnasium adapter's observation). ``observation_space(agent)`` and
``action_space(agent)`` return the same (cached) object on every call.
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np
import torch
from gymnasium import spaces

from .gym_env import _scalar, final_positions, graph_space, world_arrays
from .registry import make

try:  # optional dependency
    from pettingzoo import ParallelEnv as _ParallelEnv
except ImportError:  # pragma: no cover - exercised only without pettingzoo
    _ParallelEnv = None

__all__ = ["OBSERVATION_MODES", "SwarmParallelEnv", "parallel_env"]

OBSERVATION_MODES = ("local", "global")

_MISSING = (
    "swarm.SwarmParallelEnv needs the optional package pettingzoo: "
    "pip install pettingzoo  (or pip install 'torch-graphblocks[pettingzoo]')"
)


class SwarmParallelEnv(_ParallelEnv if _ParallelEnv is not None else object):  # type: ignore[misc]
    """One world of a swarm task as a PettingZoo ``ParallelEnv`` (see the module docstring).

    ``SwarmParallelEnv(task="rendezvous", num_agents=10, observation="local", render_mode=None, **options)``;
    ``options`` go to :func:`swarm.make` (``num_envs`` is always 1). Attribute ``swarm_env``: the batched env.
    """

    metadata: dict[str, Any] = {
        "name": "swarm_v0",
        "render_modes": ["rgb_array"],
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(
        self,
        task: str = "rendezvous",
        num_agents: int = 10,
        observation: str = "local",
        render_mode: Optional[str] = None,
        **options: Any,
    ) -> None:
        if _ParallelEnv is None:
            raise ImportError(_MISSING)
        if observation not in OBSERVATION_MODES:
            raise ValueError(f"observation: expected one of {OBSERVATION_MODES}, got {observation!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        options.pop("num_envs", None)
        self.swarm_env = make(task, num_envs=1, num_agents=num_agents, **options)
        self.task = task
        self.observation_mode = observation
        self.render_mode = render_mode
        self.possible_agents = [f"agent_{i}" for i in range(num_agents)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        # one space object per agent, returned as is on every call (spaces are seeded per agent)
        self._observation_spaces = {a: graph_space(self.swarm_env) for a in self.possible_agents}
        self._action_spaces = {a: spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32) for a in self.possible_agents}
        self._final_state: Optional[dict[str, torch.Tensor]] = None

    # ---- spaces
    def observation_space(self, agent: str) -> spaces.Graph:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    # ---- episodes
    def reset(self, seed: Optional[int] = None, options: Optional[dict[str, Any]] = None):
        start = (options or {}).get("start", "random")
        obs = self.swarm_env.reset(seed=seed, start=start)
        self.agents = list(self.possible_agents)
        self._final_state = None
        return self._observations(obs), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("SwarmParallelEnv.step called with no live agents: call reset()")
        N = len(self.possible_agents)
        a = np.zeros((N, 2), dtype=np.float32)
        for agent, act in actions.items():
            a[self._index[agent]] = np.asarray(act, dtype=np.float32).reshape(2)
        obs, reward, terminated, truncated, info = self.swarm_env.step(
            torch.as_tensor(a, dtype=self.swarm_env.dtype, device=self.swarm_env.device).reshape(1, N, 2)
        )
        shown = info.get("final_obs", obs)
        self._final_state = final_positions(info) if "final_positions" in info else None
        metrics = {
            k: _scalar(v[0])
            for k, v in info.items()
            if isinstance(v, torch.Tensor) and v.dim() == 1 and k != "final_mask"
        }
        agents = self.agents
        r, term, trunc = float(reward[0]), bool(terminated[0]), bool(truncated[0])
        observations = self._observations(shown)
        out = (
            {a: observations[a] for a in agents},
            {a: r for a in agents},
            {a: term for a in agents},
            {a: trunc for a in agents},
            {a: dict(metrics) for a in agents},
        )
        if term or trunc:
            self.agents = []
        return out

    def _observations(self, obs: Any) -> dict[str, spaces.GraphInstance]:
        nodes, edges, links = world_arrays(obs, 0)
        if self.observation_mode == "global":
            g = spaces.GraphInstance(nodes, edges, links)
            return {a: g for a in self.possible_agents}
        out = {}
        receivers = links[:, 1]
        for i, agent in enumerate(self.possible_agents):
            sel = np.flatnonzero(receivers == i)
            k = sel.shape[0]
            local_nodes = np.concatenate([nodes[i : i + 1], nodes[links[sel, 0]]], axis=0)
            local_links = np.stack([np.arange(1, k + 1), np.zeros(k, dtype=np.int64)], axis=1).astype(np.int64)
            out[agent] = spaces.GraphInstance(local_nodes, edges[sel], local_links.reshape(k, 2))
        return out

    def render(self) -> Optional[np.ndarray]:
        if self.render_mode != "rgb_array":
            return None
        from .render import render_frame

        return render_frame(self.swarm_env, world=0, final_state=self._final_state)

    def close(self) -> None:
        self.agents = []


def parallel_env(**kwargs: Any) -> SwarmParallelEnv:
    """PettingZoo-style factory: ``swarm.parallel_env(task="pursuit", num_agents=10)``."""
    return SwarmParallelEnv(**kwargs)
