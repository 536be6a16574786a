"""Regenerate the example figures of docs/swarm.md: ``python docs/figures/make_figures.py``.

- ``rendezvous_random_circle.png``: rendezvous (10 agents, W = 12, torus, 24 steps) from the circle
  start under uniform random actions (seed 0): what an untrained policy does.
- ``rendezvous_gather_circle.png``: the same start under :func:`swarm.gather_policy` (each
  agent heads for the mean minimum-image offset of the others): the swarm meets.
- ``pursuit_chase.png``: single-evader pursuit (10 agents, voronoi evader at twice their speed, W = 100,
  torus) from a random start (seed 1) under :func:`swarm.chase_policy` (everyone runs at its
  nearest evader), at most 120 steps.
- ``boxes_herd.png``: box clustering (6 agents, 9 boxes of 3 clusters, W = 12, torus, 150 steps) from a
  random start (seed 2) under :func:`swarm.herd_policy`; boxes are coloured by cluster.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

import swarm  # noqa: E402
from swarm import chase_policy, gather_policy, herd_policy, random_policy  # noqa: E402


def main() -> None:
    torch.set_num_threads(1)
    env = swarm.make("rendezvous", num_envs=1, num_agents=10)
    swarm.render_episode(
        env, HERE / "rendezvous_random_circle.png", random_policy(0), start="circle", seed=0, figsize=(4.5, 4.5), dpi=90
    )
    swarm.render_episode(
        env, HERE / "rendezvous_gather_circle.png", gather_policy(), start="circle", seed=0, figsize=(4.5, 4.5), dpi=90
    )
    env = swarm.make("pursuit", num_envs=1, num_agents=10)
    traj = swarm.rollout(env, chase_policy(), start="random", seed=1, max_steps=120)
    swarm.render_episode(traj, HERE / "pursuit_chase.png", figsize=(4.5, 4.5), dpi=90)
    boxes_figure()
    for p in sorted(HERE.glob("*.png")):
        print(f"{p.relative_to(HERE.parents[1])}: {p.stat().st_size / 1024:.0f} KiB")


def boxes_figure() -> None:
    env = swarm.make("box_clustering", num_envs=1, num_agents=6, num_boxes=9, num_clusters=3, max_steps=150)
    swarm.render_episode(
        env, HERE / "boxes_herd.png", herd_policy(), start="random", seed=2, figsize=(4.5, 4.5), dpi=90
    )


if __name__ == "__main__":
    main()
