"""Scripted baselines for the dispersion sweep (docs/results.md, 6.3): the final-step scores from the
circle start of standing still, uniform random actions and :func:`swarm.spread_policy`, for
each reward function, evaluated exactly as the trained runs are (``ppo.run_episodes``, 8 worlds,
seed 12345, the 6.3 spec's env: 10 agents, torus of side 12, 24 steps).

    python experiments/dispersion_baselines.py
    python experiments/dispersion_baselines.py --start random --episodes 64 --functions x   # 6.3b

``--start random --episodes 64`` runs the evaluation protocol's random-start set instead (64 worlds
seeded 12345: the starts every trained run is evaluated on, ``eval.seed``). Prints a markdown table:
per reward function and policy, the episode return, the final reward (``c_d S - c_v v_p``), the final
spread score ``S`` of that reward function, the mean nearest-neighbour distance and the mean pairwise
distance (units of W).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import swarm  # noqa: E402
from ppo import run_episodes  # noqa: E402
from swarm import random_policy, spread_policy  # noqa: E402

FUNCTIONS = ("x", "x^2", "sqrt", "min", "max")


def stand_still(obs, env):
    return torch.zeros(env.num_envs, env.num_agents, env.action_size)


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--start", choices=("circle", "random"), default="circle")
    parser.add_argument("--episodes", type=int, default=8, help="worlds (default 8, as the 6.3 sweep)")
    parser.add_argument("--functions", nargs="+", choices=FUNCTIONS, default=list(FUNCTIONS))
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes: expected a positive int, got {args.episodes}")
    torch.set_num_threads(1)
    policies = {"stand still": stand_still, "random": random_policy(0), "spread (scripted)": spread_policy()}
    print(
        "| reward | policy | return | final reward | final dispersion score | nearest-neighbour distance | "
        "mean pairwise distance |"
    )
    print("|---|---|---|---|---|---|---|")
    for fn in args.functions:
        for name, policy in policies.items():
            env = swarm.make(
                "dispersion",
                num_envs=args.episodes,
                num_agents=10,
                world_size=12.0,
                max_steps=24,
                torus=True,
                dispersion_fn=fn,
            )
            r = run_episodes(policy, env, start=args.start, seed=12345)
            print(
                f"| {fn} | {name} | {r['mean_return']:.3f} | {r['final_reward']:.4f} | "
                f"{r['final_dispersion_score']:.4f} | "
                f"{r['final_nearest_neighbor_distance']:.4f} | {r['final_mean_pairwise_distance']:.4f} |"
            )


if __name__ == "__main__":
    main()
