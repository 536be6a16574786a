"""Small fake swarm envs that follow docs/CONTRACTS.md (used by the ppo tests), and their checks.

``make(name, num_envs, num_agents, **options)`` mirrors ``swarm.make`` for "rendezvous" (a
``GraphsTuple`` of fully connected worlds) and "pursuit" (a ``HeteroGraphsTuple`` with node types
agent/evader and edge types (agent, agent), (evader, agent)). Torus world, direct dynamics.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import torch
from torch import Tensor

from graphblocks import EdgeType, GraphsTuple, HeteroGraphsTuple

AA = EdgeType("agent", "agent")
EA = EdgeType("evader", "agent")


def _full_edges(B: int, N: int) -> tuple[Tensor, Tensor]:
    i, j = torch.meshgrid(torch.arange(N), torch.arange(N), indexing="ij")
    mask = i != j
    recv, send = i[mask], j[mask]
    offsets = (torch.arange(B) * N).repeat_interleave(recv.numel())
    return send.repeat(B) + offsets, recv.repeat(B) + offsets


def _rel(src: Tensor, dst: Tensor, W: float) -> Tensor:
    d = src - dst
    d = d - W * torch.round(d / W)  # minimum image on the torus
    return torch.cat([d, d.norm(dim=-1, keepdim=True)], -1) / W


class FakeRendezvous:
    is_hetero = False
    agent_type: Optional[str] = None
    action_size = 2
    catch_radius: Optional[float] = None

    def __init__(
        self,
        num_envs: int = 2,
        num_agents: int = 3,
        world_size: float = 12.0,
        max_steps: int = 8,
        max_speed: float = 0.24,
        torus: bool = True,
        **unused: Any,
    ) -> None:
        self.num_envs, self.num_agents = num_envs, num_agents
        self.world_size, self.max_steps, self.max_speed, self.torus = float(world_size), max_steps, max_speed, torus
        self.generator = torch.Generator().manual_seed(0)
        self.positions = torch.zeros(num_envs, num_agents, 2)
        self.velocities = torch.zeros(num_envs, num_agents, 2)
        self.elapsed = torch.zeros(num_envs, dtype=torch.int64)
        self._start = "random"
        self._senders, self._receivers = _full_edges(num_envs, num_agents)

    def _start_positions(self) -> Tensor:
        B, N, W = self.num_envs, self.num_agents, self.world_size
        if self._start == "circle":
            a = 2 * math.pi * torch.arange(N) / N
            return (W / 2 + W / 4 * torch.stack([a.cos(), a.sin()], -1)).expand(B, N, 2).clone()
        return W * (0.05 + 0.9 * torch.rand(B, N, 2, generator=self.generator))

    def reset(self, seed: Optional[int] = None, start: str = "random") -> Any:
        if seed is not None:
            self.generator.manual_seed(seed)
        self._start = start
        self.positions = self._start_positions()
        self.elapsed.zero_()
        return self._observe()

    def set_state(self, positions=None, velocities=None, elapsed=None) -> None:
        if positions is not None:
            self.positions = positions.clone()
        if velocities is not None:
            self.velocities = velocities.clone()
        if elapsed is not None:
            self.elapsed = elapsed.clone()

    def _observe(self) -> Any:
        B, N = self.num_envs, self.num_agents
        p = self.positions.reshape(B * N, 2)
        return GraphsTuple(
            nodes=torch.ones(B * N, 1),
            edges=_rel(p[self._senders], p[self._receivers], self.world_size),
            senders=self._senders,
            receivers=self._receivers,
            globals=None,
            n_node=torch.full((B,), N),
            n_edge=torch.full((B,), N * (N - 1)),
        )

    def task_positions(self) -> dict[str, Tensor]:
        return {}

    def _mean_distance(self) -> Tensor:
        d = self.positions[:, :, None] - self.positions[:, None]
        d = d - self.world_size * torch.round(d / self.world_size)
        N = self.num_agents
        return d.norm(dim=-1).sum((1, 2)) / (N * (N - 1)) / self.world_size

    def _reward(self, a: Tensor) -> tuple[Tensor, dict]:
        dist = self._mean_distance()
        return -dist - 0.1 * a.pow(2).mean((1, 2)), {"mean_pairwise_distance": dist}

    def step(self, actions: Tensor):
        a = actions.clamp(-1, 1)
        self.positions = torch.remainder(self.positions + self.max_speed * a, self.world_size)
        self.velocities = a
        reward, info = self._reward(a)
        self.elapsed += 1
        terminated = torch.zeros(self.num_envs, dtype=torch.bool)
        truncated = self.elapsed >= self.max_steps
        if bool(truncated.any()):
            info["final_obs"] = self._observe()
            info["final_mask"] = truncated.clone()
            info["final_positions"] = self.positions.clone()  # the swarm contract: the state before the reset
            for body, positions in self.task_positions().items():
                info[f"final_{body}_positions"] = positions.clone()
            new = self._start_positions()
            self.positions = torch.where(truncated[:, None, None], new, self.positions)
            self.elapsed = torch.where(truncated, torch.zeros_like(self.elapsed), self.elapsed)
        return self._observe(), reward, terminated, truncated, info


class FakePursuit(FakeRendezvous):
    """One evader that stands still; reward: minus the distance of the nearest agent."""

    is_hetero = True
    agent_type = "agent"

    def reset(self, seed: Optional[int] = None, start: str = "random") -> Any:
        obs = super().reset(seed, start)
        self.evader = self.world_size * torch.rand(self.num_envs, 1, 2, generator=self.generator)
        return self._observe() if obs is not None else obs

    def _observe(self) -> Any:
        if not hasattr(self, "evader"):
            self.evader = torch.zeros(self.num_envs, 1, 2)
        B, N = self.num_envs, self.num_agents
        homo = super()._observe()
        p = self.positions.reshape(B * N, 2)
        ea_recv = torch.arange(B * N)
        ea_send = torch.arange(B).repeat_interleave(N)
        ea = _rel(self.evader.reshape(B, 2)[ea_send], p[ea_recv], self.world_size)
        return HeteroGraphsTuple(
            nodes={"agent": torch.ones(B * N, 1), "evader": torch.ones(B, 1)},
            n_node={"agent": torch.full((B,), N), "evader": torch.ones(B, dtype=torch.int64)},
            edges={AA: homo.edges, EA: ea},
            senders={AA: homo.senders, EA: ea_send},
            receivers={AA: homo.receivers, EA: ea_recv},
            n_edge={AA: homo.n_edge, EA: torch.full((B,), N)},
        )

    def task_positions(self) -> dict[str, Tensor]:
        """``{"evader": [B, 1, 2]}``, as the swarm pursuit env (``swarm.rollout`` records it)."""
        return {"evader": self.evader}

    def _reward(self, a: Tensor) -> tuple[Tensor, dict]:
        d = self.positions - self.evader
        d = (d - self.world_size * torch.round(d / self.world_size)).norm(dim=-1).min(1).values / self.world_size
        return -d, {"min_distance": d}


def make(name: str, num_envs: int = 2, num_agents: int = 3, **options: Any) -> Any:
    envs = {"rendezvous": FakeRendezvous, "pursuit": FakePursuit}
    return envs[name](num_envs=num_envs, num_agents=num_agents, **options)


# ----------------------------------------------------------------------------- checks of the fakes


def test_fake_rendezvous_follows_the_contract() -> None:
    env = make("rendezvous", num_envs=2, num_agents=3, max_steps=2)
    obs = env.reset(seed=0)
    assert isinstance(obs, GraphsTuple) and obs.num_graphs == 2 and obs.nodes.shape == (6, 1)
    obs.validate()
    obs, r, term, trunc, info = env.step(torch.zeros(2, 3, 2))
    assert r.shape == (2,) and not trunc.any() and "final_obs" not in info
    obs, r, term, trunc, info = env.step(torch.zeros(2, 3, 2))
    assert trunc.all() and info["final_mask"].all() and isinstance(info["final_obs"], GraphsTuple)


def test_fake_pursuit_is_hetero() -> None:
    env = make("pursuit", num_envs=2, num_agents=3)
    obs = env.reset(seed=0)
    assert isinstance(obs, HeteroGraphsTuple)
    obs.validate()
    assert obs.nodes["agent"].shape == (6, 1) and set(obs.edge_types) == {AA, EA}
