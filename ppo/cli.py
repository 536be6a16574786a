"""Command line: ``python -m ppo train | evaluate | defaults``.

::

    python -m ppo train TASK [--config F.toml] [--set key=value ...] [--out DIR]
    python -m ppo evaluate RUN [--agents M] [--episodes K] [--start circle|random] [--sample] [--device D]
    python -m ppo defaults [TASK]          # every option with its default, as commented TOML
    python -m ppo sweep SPEC.toml [--workers W] [--backend local|slurm]    # see ppo.sweeps
    python -m ppo summarize SWEEP | evaluate-sweep SWEEP --agents 5,10,20 | plot SWEEP --y METRIC --group-by KEY

``train`` resumes when ``DIR`` already holds a checkpoint of the same configuration.
Exit codes: 0 done, 1 bad configuration or arguments, 3 training stopped on a non-finite value
(the last good checkpoint is kept).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Optional, Sequence

from .checkpoint import atomic_write_json
from .config import ConfigError, config_to_toml, make_config

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ppo", description="PPO with a GNN actor-critic for swarm tasks")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train (or resume) a run")
    t.add_argument("task", help="swarm task: rendezvous | dispersion | pursuit")
    t.add_argument("--config", help="TOML file with options (see `python -m ppo defaults`)")
    t.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one option, e.g. --set ppo.learning_rate=1e-3 (repeatable)")
    t.add_argument("--out", help="run directory (default: runs/TASK-YYYYmmdd-HHMMSS); resumes if it has a checkpoint")

    e = sub.add_parser("evaluate", help="evaluate a trained run; writes RUN/eval-*.json")
    e.add_argument("run", help="run directory (holds checkpoint.pt)")
    e.add_argument("--agents", type=int, help="number of agents (default: as in training)")
    e.add_argument("--episodes", type=int, help="number of episodes (default: eval.episodes)")
    e.add_argument("--start", choices=("circle", "random"), help="start formation (default: eval.start)")
    e.add_argument("--sample", action="store_true", help="sample actions instead of the Gaussian mean")
    e.add_argument("--device", choices=("cpu", "cuda", "auto"),
                   help="evaluate on this device instead of the run's train.device (e.g. a CUDA run on a CPU machine)")
    e.add_argument("--output", help="metrics JSON path (default: RUN/eval-<start>-<M>agents.json)")

    d = sub.add_parser("defaults", help="print every option with its default and documentation")
    d.add_argument("task", nargs="?", help="apply this task's preset")

    from .sweeps import register_commands  # sweep, summarize, evaluate-sweep, plot

    register_commands(sub)
    return p


def _train(args: argparse.Namespace) -> int:
    from .train import NonFiniteError, Trainer

    config = make_config(args.task, args.config, args.overrides)
    out = args.out or os.path.join("runs", f"{args.task}-{time.strftime('%Y%m%d-%H%M%S')}")
    trainer = Trainer(config, out)
    try:
        row = trainer.run()
    except NonFiniteError as e:
        print(f"error: training stopped: {e}. The last good checkpoint ({trainer.path('checkpoint.pt')}) "
              "is kept; nothing after it was saved.", file=sys.stderr)
        return 3
    summary = {k: v for k, v in row.items() if k.startswith("eval_") or k in ("iteration", "time", "agent_steps")}
    print(json.dumps({"run": out, **summary}, indent=2))
    print(f"\nResults are in {out}/: metrics.csv, learning_curve.png, eval_episode.png, checkpoint.pt "
          f"(TensorBoard: tensorboard --logdir {out}). Evaluate with: python -m ppo evaluate {out}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from .train import load_run

    trainer = load_run(args.run, device=args.device)
    if args.sample:
        trainer.config.eval.deterministic = False
    result = trainer.evaluate(num_agents=args.agents, episodes=args.episodes, start=args.start)
    result["checkpoint_iteration"] = trainer.iteration
    path = args.output or os.path.join(args.run, f"eval-{result['start']}-{result['num_agents']}agents.json")
    atomic_write_json(path, result)
    print(json.dumps(result, indent=2))
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if hasattr(args, "func"):
            return args.func(args)
        if args.command == "train":
            return _train(args)
        if args.command == "evaluate":
            return _evaluate(args)
        print(config_to_toml(make_config(args.task)))
        return 0
    except (ConfigError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
