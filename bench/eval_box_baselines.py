"""Scripted baselines of box clustering: how far each policy gets the clusters together.

::

    python -m bench.eval_box_baselines [--episodes 64] [--clusters 2 3] [--starts random circle]
        [--agents 10] [--boxes-per-cluster 3] [--radius R] [--max-steps 200] [--seed 0]

Every policy plays ``--episodes`` episodes (parallel worlds) of ``swarm.make("box_clustering", ...)``
with the env defaults (W = 12, 200 steps unless ``--max-steps``, box radius 0.04 W) and
``num_boxes = boxes-per-cluster * C``,
with :func:`ppo.run_episodes` (the loop of ``python -m ppo evaluate``):

- ``still``: every action 0 (the boxes stay where they started: the start's cluster distance);
- ``random``: uniform actions in ``[-1, 1]^2`` (:func:`swarm.random_policy`);
- ``herd``: :func:`swarm.herd_policy` (push the nearest stray box straight at its cluster's centroid).

Columns: ``clustered_rate`` (episodes ending with every cluster's mean pairwise box distance <= 0.1 W),
``mean_clustered_time`` (first step it held), ``final_cluster_distance`` (the sum over clusters, units of
W), ``mean_return``. ``--radius R`` culls the observation graph (the scripted policies read the state,
so it changes nothing for them; it is there to check that the env runs with it).
"""

from __future__ import annotations

import argparse
from typing import Any, Optional

import torch

import swarm
from ppo import run_episodes

COLUMNS = ("clustered_rate", "mean_clustered_time", "final_cluster_distance", "mean_return")


def still_policy(obs: Any, env: Any) -> torch.Tensor:
    return torch.zeros(env.num_envs, env.num_agents, 2, dtype=env.dtype, device=env.device)


def main(argv: Optional[list[str]] = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--clusters", type=int, nargs="+", default=[2, 3])
    p.add_argument("--starts", nargs="+", default=["random", "circle"], choices=list(swarm.START_MODES))
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--boxes-per-cluster", type=int, default=3)
    p.add_argument("--radius", type=float, default=None, help="radius culling of the observation (world units)")
    p.add_argument("--max-steps", type=int, default=200, help="episode length (the box_clustering ppo preset: 100)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    culling = {} if args.radius is None else {"culling": "radius", "radius": args.radius}
    policies = {
        "still": lambda: still_policy,
        "random": lambda: swarm.random_policy(args.seed),
        "herd": swarm.herd_policy,
    }
    print(f"{'C':>2} {'start':<7} {'policy':<7} " + " ".join(f"{c:>22}" for c in COLUMNS))
    for C in args.clusters:
        for start in args.starts:
            for name, build in policies.items():
                env = swarm.make(
                    "box_clustering",
                    num_envs=args.episodes,
                    num_agents=args.agents,
                    num_clusters=C,
                    num_boxes=args.boxes_per_cluster * C,
                    max_steps=args.max_steps,
                    seed=args.seed,
                    **culling,
                )
                r = run_episodes(build(), env, start=start, seed=args.seed)
                print(f"{C:>2} {start:<7} {name:<7} " + " ".join(f"{r[c]:>22.3f}" for c in COLUMNS))


if __name__ == "__main__":
    main()
