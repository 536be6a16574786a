"""Scripted references for the culling sweep (docs/results.md, 6.4b): what the observation graph allows.

On the evaluation protocol's 64 random starts (seed 12345, the starts every trained run is evaluated
on) of the 6.4b env (8 agents, torus of side 12, 24 steps), for each observation setting:

- the fraction of starts whose observation graph is connected at the start (weakly, for kNN's
  directed graph): with a disconnected graph that stays disconnected, no number of hops joins the
  parts, so it bounds what a policy that only follows its neighbours can gather;
- ``stand still`` (zero actions), ``gather`` (:func:`swarm.gather_policy`: every agent heads for the
  mean offset of all others, ignoring the culling: the all-seeing bound) and ``local gather`` (every
  agent heads for the mean offset of the neighbours it observes, a 1-hop consensus rule; an agent
  that observes nobody stands still): the solved rate (final mean pairwise distance <= 0.02 W) with
  its 95 % Wilson interval and the final mean pairwise distance (units of W).

    python experiments/culling_baselines.py
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Optional

import torch
from torch import Tensor

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import swarm  # noqa: E402
from ppo import run_episodes  # noqa: E402
from ppo.statistics import wilson_interval  # noqa: E402
from swarm import gather_policy, minimum_image  # noqa: E402

#: label -> culling options, as experiments/6.4b-rendezvous-culling-random-starts.toml
OBSERVATIONS: dict[str, dict[str, Any]] = {
    "none": {},
    "knn25 (k = 2)": {"culling": "knn", "k": 2},
    "radius25 (r = 3)": {"culling": "radius", "radius": 3.0},
    "radius12.5 (r = 1.5)": {"culling": "radius", "radius": 1.5},
}
EPISODES, SEED = 64, 12345


def make_env(options: dict[str, Any]) -> Any:
    return swarm.make(
        "rendezvous", num_envs=EPISODES, num_agents=8, world_size=12.0, max_steps=24, torus=True, **options
    )


def stand_still(obs: Any, env: Any) -> Tensor:
    """Zero actions ``[B, N, 2]``."""
    return torch.zeros(env.num_envs, env.num_agents, env.action_size)


def local_gather(obs: Any, env: Any) -> Tensor:
    """Actions ``[B, N, 2]``: full speed (capped as :func:`swarm.gather_policy`) toward the mean
    minimum-image offset of the senders of each agent's incoming edges; zero for an agent without any."""
    B, N = env.num_envs, env.num_agents
    p = env.positions.reshape(B * N, 2)
    v = minimum_image(p[obs.senders] - p[obs.receivers], env.world_size, env.torus)  # [E, 2]
    total = torch.zeros(B * N, 2).index_add_(0, obs.receivers, v)
    count = torch.zeros(B * N).index_add_(0, obs.receivers, torch.ones(len(obs.receivers)))
    offset = total / count.clamp(min=1)[:, None]
    norm = torch.linalg.vector_norm(offset, dim=-1, keepdim=True)
    speed = (norm / env.max_speed).clamp(max=1.0)
    return (offset / norm.clamp(min=1e-9) * speed).reshape(B, N, 2)


def connected_fraction(obs: Any, B: int, N: int) -> float:
    """Fraction of the ``B`` graphs (``N`` nodes each, global node indices) that are (weakly) connected."""
    adj = torch.zeros(B * N, B * N, dtype=torch.bool)
    adj[obs.senders, obs.receivers] = True
    adj = adj | adj.T
    reach = torch.eye(B * N, dtype=torch.bool)
    for _ in range(N):
        reach = reach | (reach.float() @ adj.float() > 0)
    per_graph = reach.reshape(B, N, B, N)
    first = torch.stack([per_graph[b, 0, b] for b in range(B)])  # [B, N]: reachable from agent 0
    return float(first.all(-1).float().mean())


def main(argv: Optional[list[str]] = None) -> None:
    torch.set_num_threads(1)
    policies = {"stand still": stand_still, "gather (all-seeing)": gather_policy(), "local gather": local_gather}
    print("| observation | graph connected at the start | policy | solved [95 % Wilson] | final distance / W |")
    print("|---|---|---|---|---|")
    for label, options in OBSERVATIONS.items():
        env = make_env(options)
        connected = connected_fraction(env.reset(seed=SEED, start="random"), EPISODES, 8)
        for name, policy in policies.items():
            r = run_episodes(policy, make_env(options), start="random", seed=SEED)
            k = round(r["solved_rate"] * EPISODES)
            low, high = wilson_interval(k, EPISODES)
            print(
                f"| {label} | {connected:.0%} | {name} | {r['solved_rate']:.1%} [{low:.1%}, {high:.1%}] | "
                f"{r['final_mean_pairwise_distance']:.4f} |"
            )


if __name__ == "__main__":
    main()
