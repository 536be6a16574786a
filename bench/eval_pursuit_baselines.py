"""Capture rate and time of a trained pursuit policy vs a random and a scripted (chase) baseline.

::

    python bench/eval_pursuit_baselines.py runs/pursuit-concat [--episodes 32] [--starts circle,random]
        [--json OUT.json] [--figure episode.png] [--max-steps N]

Every policy plays ``--episodes`` episodes (parallel worlds) of the run's own env configuration
(``config.toml`` of the run: task, agents, world, episode length, evader) from each start, with
:func:`ppo.evaluate_actions` / :func:`ppo.evaluate_policy` (the same loop as ``python -m ppo evaluate``):

- ``trained``: the checkpoint's policy, acting with the Gaussian mean (deterministic; from the fixed
  circle start all episodes are then the same one, so the rate is 0 or 1);
- ``trained-sampled``: the same policy sampling its actions (the policy it was trained as);
- ``random``: uniform actions in ``[-1, 1]^2`` (:func:`swarm.random_policy`);
- ``chase``: every agent runs at full speed straight at the evader (:func:`swarm.chase_policy`).

Metrics (see :mod:`ppo.evaluate`): ``capture_rate`` (fraction of episodes with a catch before the step
limit), ``mean_capture_time`` (steps to the catch, over the caught episodes), ``mean_return``.
``--figure`` draws one evaluation episode (agents and evader) of the trained policy from the circle start.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import attrs
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import swarm  # noqa: E402
from ppo import evaluate_actions, evaluate_policy, load_run, policy_action_fn  # noqa: E402
from ppo.train import make_env  # noqa: E402

KEYS = ("capture_rate", "mean_capture_time", "mean_return", "mean_episode_length", "final_min_evader_distance")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", help="run directory (checkpoint.pt, config.toml)")
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--starts", default="circle,random")
    p.add_argument("--policies", default="trained,trained-sampled,random,chase")
    p.add_argument("--seed", type=int, default=12345, help="seed of the evaluation env and of the sampled actions")
    p.add_argument("--json", help="write the results here (default: RUN/baselines.json)")
    p.add_argument("--figure", help="PNG of one trained evaluation episode from the circle start")
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="episode length of the evaluation episodes (default: the run's env.options.max_steps)",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    trainer = load_run(args.run)
    if args.max_steps is not None:
        env_cfg = attrs.evolve(trainer.config.env, options={**trainer.config.env.options, "max_steps": args.max_steps})
        trainer.config = attrs.evolve(trainer.config, env=env_cfg)
    results = []
    for start in args.starts.split(","):
        for name in args.policies.split(","):
            env = make_env(trainer.config, num_envs=args.episodes)
            if name in ("trained", "trained-sampled"):
                r = evaluate_policy(
                    trainer.policy,
                    trainer.obs_normalizer,
                    env,
                    start=start,
                    deterministic=name == "trained",
                    seed=args.seed,
                )
            elif name == "random":
                r = evaluate_actions(swarm.random_policy(args.seed), env, start=start, seed=args.seed)
            elif name == "chase":
                r = evaluate_actions(swarm.chase_policy(), env, start=start, seed=args.seed)
            else:
                p.error(f"unknown policy {name!r}")
            row = {"policy": name, "start": start, "episodes": args.episodes, **{k: r.get(k) for k in KEYS}}
            results.append(row)
            print(
                f"{start:6s} {name:16s} capture_rate={row['capture_rate']:.3f} "
                f"mean_capture_time={row['mean_capture_time']:.1f} mean_return={row['mean_return']:.2f}",
                flush=True,
            )
    out = {
        "run": args.run,
        "checkpoint_iteration": trainer.iteration,
        "agent_steps": trainer.global_step * trainer.num_agents,
        "env": trainer.config.env.options,
        "results": results,
    }
    path = args.json or os.path.join(args.run, "baselines.json")
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=2)
    os.replace(tmp, path)  # atomic: an interrupted run never leaves a half-written file
    if args.figure:
        env = make_env(trainer.config, num_envs=1)
        swarm.render_episode(
            env,
            args.figure,
            policy_fn=policy_action_fn(trainer.policy, trainer.obs_normalizer),
            start="circle",
            seed=args.seed,
            figsize=(4.5, 4.5),
            dpi=90,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
