"""Capture rate and time of a trained pursuit policy vs scripted baselines (random, chase, voronoi).

::

    python -m bench.eval_pursuit_baselines runs/pursuit-concat [--episodes 32] [--starts circle,random]
        [--json OUT.json] [--figure episode.png] [--max-steps N]
    python -m bench.eval_pursuit_baselines --config experiments/configs/pursuit-ma-envs.toml \
        --episodes 64 --starts random --policies random,chase,voronoi      # baselines only, no run

Every policy plays ``--episodes`` episodes (parallel worlds) of the run's own env configuration
(``config.toml`` of the run: task, agents, world, episode length, evader), or of ``--config`` (a TOML file
of ``python -m ppo train pursuit --config``), from each start, with :func:`ppo.run_episodes` /
:func:`ppo.evaluate_policy` (the same loop as ``python -m ppo evaluate``):

- ``trained``: the checkpoint's policy, acting with the Gaussian mean (deterministic; from the fixed
  circle start all episodes are then the same one, so the rate is 0 or 1);
- ``trained-sampled``: the same policy sampling its actions (the policy it was trained as);
- ``random``: uniform actions in ``[-1, 1]^2`` (:func:`swarm.random_policy`);
- ``chase``: every agent runs at full speed straight at the evader (:func:`swarm.chase_policy`);
- ``voronoi``: the agents sharing a ridge with the evader's Voronoi cell head for its midpoint, the others
  chase (Zhou et al. 2016, :func:`swarm.voronoi_pursuit_policy`);
- ``chase-hopsK`` (K = 1, 2, ...): chase of the evaders an agent could know of after K message-passing hops
  on the culled observation graph, the others stand still (:func:`swarm.hop_limited_chase_policy`).

``--set KEY=VALUE`` (repeatable, with ``--config``) overrides an option of the file, e.g.
``--set env.options.evader_edge_radius=20.0 --set env.options.culling=radius --set env.options.radius=25.0``.

Metrics (see :mod:`ppo.evaluate`): ``capture_rate`` (fraction of episodes with a catch before the step
limit), ``mean_capture_time`` (steps to the catch, over the caught episodes), ``mean_return``; the table
adds the Wilson 95 % interval of the capture rate. Multi-evader pursuit (``num_evaders > 1``, e.g.
``experiments/configs/pursuit-multi-ma-envs.toml``) adds ``catches_per_episode`` (the mean over episodes
of ``info["episode_catches"]`` at the episode's end) with its 95 % bootstrap interval over the episodes
(``catches_low`` / ``catches_high``, :func:`ppo.statistics.stratified_bootstrap_ci` of the mean).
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
from ppo import evaluate_policy, load_run, make_config, policy_action_fn, run_episodes  # noqa: E402
from ppo.statistics import stratified_bootstrap_ci, wilson_interval  # noqa: E402
from ppo.train import make_env  # noqa: E402

KEYS = (
    "capture_rate",
    "mean_capture_time",
    "mean_return",
    "mean_episode_length",
    "final_min_evader_distance",
    "final_mean_evader_distance",
)


class EpisodeCatches:
    """The env, recording each world's ``info["episode_catches"]`` at the step its episode ends.

    :func:`ppo.run_episodes` reports means only; the per-episode catches give the interval of their mean.
    ``catches [B]`` (float64, NaN until the world's first episode ended) is the first episode's count.
    """

    def __init__(self, env):
        self.env = env
        self.catches = torch.full((env.num_envs,), float("nan"), dtype=torch.float64)

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, *args, **kwargs):
        self.catches.fill_(float("nan"))
        return self.env.reset(*args, **kwargs)

    def step(self, actions):
        out = self.env.step(actions)
        terminated, truncated, info = out[2], out[3], out[4]
        first = (terminated | truncated).cpu() & torch.isnan(self.catches)
        self.catches = torch.where(first, info["episode_catches"].cpu().to(torch.float64), self.catches)
        return out


def markdown_table(results: list[dict]) -> str:
    """The results as a markdown table (capture rate with its Wilson 95 % interval; multi-evader runs
    add catches per episode with its bootstrap 95 % interval)."""
    multi = any("catches_per_episode" in r for r in results)
    head = "| start | policy | episodes | capture rate [95 % CI] | mean capture time (steps) | mean return |"
    rule = "|---|---|---:|---|---:|---:|"
    if multi:
        head, rule = head + " catches per episode [95 % CI] |", rule + "---|"
    lines = [head, rule]
    for r in results:
        lo, hi = wilson_interval(round(r["capture_rate"] * r["episodes"]), r["episodes"])
        line = (
            f"| {r['start']} | {r['policy']} | {r['episodes']} | {100 * r['capture_rate']:.1f} % "
            f"[{100 * lo:.1f}, {100 * hi:.1f}] | {r['mean_capture_time']:.1f} | {r['mean_return']:.1f} |"
        )
        if multi:
            line += f" {r['catches_per_episode']:.2f} [{r['catches_low']:.2f}, {r['catches_high']:.2f}] |"
        lines.append(line)
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", nargs="?", help="run directory (checkpoint.pt, config.toml)")
    p.add_argument("--config", help="TOML config of a pursuit run (instead of RUN: scripted baselines only)")
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--starts", default="circle,random")
    p.add_argument(
        "--policies",
        help="comma-separated (default: trained,trained-sampled,random,chase,voronoi; without RUN "
        "random,chase,voronoi)",
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a --config option")
    p.add_argument("--seed", type=int, default=12345, help="seed of the evaluation env and of the sampled actions")
    p.add_argument("--json", help="write the results here (default: RUN/baselines.json; none without RUN)")
    p.add_argument("--figure", help="PNG of one trained evaluation episode from the circle start")
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="episode length of the evaluation episodes (default: the run's env.options.max_steps)",
    )
    args = p.parse_args(argv)
    if (args.run is None) == (args.config is None):
        p.error("give either RUN or --config")
    torch.set_num_threads(1)
    if args.set and args.config is None:
        p.error("--set needs --config")
    if args.run is not None:
        trainer = load_run(args.run)
        config = trainer.config
        policies = args.policies or "trained,trained-sampled,random,chase,voronoi"
    else:
        trainer = None
        config = make_config("pursuit", args.config, args.set)
        policies = args.policies or "random,chase,voronoi"
        if args.figure or any(name.startswith("trained") for name in policies.split(",")):
            p.error("trained policies and --figure need RUN")
    if args.max_steps is not None:
        env_cfg = attrs.evolve(config.env, options={**config.env.options, "max_steps": args.max_steps})
        config = attrs.evolve(config, env=env_cfg)
    scripted = {
        "random": lambda: swarm.random_policy(args.seed),
        "chase": swarm.chase_policy,
        "voronoi": swarm.voronoi_pursuit_policy,
    }
    results = []
    for start in args.starts.split(","):
        for name in policies.split(","):
            env = EpisodeCatches(make_env(config, num_envs=args.episodes))
            if name in ("trained", "trained-sampled"):
                r = evaluate_policy(
                    trainer.policy,
                    trainer.obs_normalizer,
                    env,
                    start=start,
                    deterministic=name == "trained",
                    seed=args.seed,
                )
            elif name in scripted:
                r = run_episodes(scripted[name](), env, start=start, seed=args.seed)
            elif name.startswith("chase-hops") and name[len("chase-hops") :].isdigit():
                policy = swarm.hop_limited_chase_policy(int(name[len("chase-hops") :]))
                r = run_episodes(policy, env, start=start, seed=args.seed)
            else:
                p.error(
                    f"unknown policy {name!r} (choose from trained, trained-sampled, "
                    f"{', '.join(scripted)}, chase-hopsK)"
                )
            row = {"policy": name, "start": start, "episodes": args.episodes, **{k: r.get(k) for k in KEYS}}
            if env.multi:
                catches = env.catches.numpy()
                row["catches_per_episode"] = float(catches.mean())
                row["catches_low"], row["catches_high"] = stratified_bootstrap_ci(catches, statistic="mean")
                row["episode_catches"] = catches.tolist()
            results.append(row)
            print(
                f"{start:6s} {name:16s} capture_rate={row['capture_rate']:.3f} "
                f"mean_capture_time={row['mean_capture_time']:.1f} mean_return={row['mean_return']:.2f}"
                + (f" catches_per_episode={row['catches_per_episode']:.2f}" if env.multi else ""),
                flush=True,
            )
    print(markdown_table(results))
    out = {
        "run": args.run,
        "config": args.config,
        "checkpoint_iteration": None if trainer is None else trainer.iteration,
        "agent_steps": None if trainer is None else trainer.global_step * trainer.num_agents,
        "env": config.env.options,
        "results": results,
    }
    path = args.json or (os.path.join(args.run, "baselines.json") if args.run else None)
    if path:
        tmp = f"{path}.tmp{os.getpid()}"
        with open(tmp, "w") as f:
            json.dump(out, f, indent=2)
        os.replace(tmp, path)  # atomic: an interrupted run never leaves a half-written file
    if args.figure:
        env = make_env(config, num_envs=1)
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
