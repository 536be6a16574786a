"""Command line: ``python -m ppo train | evaluate | defaults``.

::

    python -m ppo train TASK [--config F.toml] [--set key=value ...] [--out DIR] [--extend]
    python -m ppo evaluate RUN [--agents M] [--episodes K] [--sample] [--device D]
                           [--team NODE_TYPE=RUN2|scripted ...] [--option KEY=VALUE ...]   # ppo.teams.pit
    python -m ppo defaults [TASK]          # every option with its default, as commented TOML
    python -m ppo sweep SPEC.toml [--workers W] [--backend local|slurm]    # see ppo.sweeps
    python -m ppo summarize SWEEP | evaluate-sweep SWEEP --agents 5,10,20 | plot SWEEP --y METRIC --group-by KEY

``train`` resumes when ``DIR`` already holds a checkpoint of the same configuration (``--extend``:
with a new ``train.num_iterations``), and locks ``DIR`` while it trains (``DIR/lock``, as sweep runs).

Every bad input (a :class:`graphblocks.InputError`: options, arguments, files, a locked or damaged
run) and every OS error (a path that cannot be written) is one line on stderr, ``error: ...``,
naming the option, argument or file; warnings are one line each too (``warning: ...``).
Exit codes: 0 done, 1 bad configuration, arguments or files, 3 training stopped on a non-finite value
(the last good checkpoint is kept), 130 interrupted (Ctrl-C; the last checkpoint is kept).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
import warnings
from typing import Any, Optional, Sequence

from graphblocks import InputError

from .arguments import positive_int
from .checkpoint import atomic_write_json
from .config import ConfigError, _parse_value, config_to_toml, make_config
from .errors import RunLockedError
from .locks import LockHeldError, describe_holder, holding_lock, lock_holder_alive, read_lock
from .sweeps import LOCK

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and exit status 1, the status of every bad input."""

    def error(self, message: str) -> Any:
        self.exit(1, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m ppo", description="PPO with a GNN actor-critic for swarm tasks")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train (or resume) a run")
    t.add_argument("task", help="swarm task: rendezvous | dispersion | pursuit | box_clustering")
    t.add_argument("--config", help="TOML file with options (see `python -m ppo defaults`)")
    t.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one option, e.g. --set ppo.learning_rate=1e-3 (repeatable)",
    )
    t.add_argument("--out", help="run directory (default: runs/TASK-YYYYmmdd-HHMMSS); resumes if it has a checkpoint")
    t.add_argument(
        "--extend",
        action="store_true",
        help="resume with a new train.num_iterations: the remaining iterations take the learning rates "
        "of a run of the new length (without --extend such a change is refused)",
    )

    e = sub.add_parser("evaluate", help="evaluate a trained run; writes RUN/eval-*.json")
    e.add_argument("run", help="run directory (holds checkpoint.pt)")
    e.add_argument("--agents", type=positive_int, help="number of agents (default: as in training)")
    e.add_argument(
        "--episodes", type=positive_int, help="random-start episodes, seeded by eval.seed (default: eval.episodes)"
    )
    e.add_argument("--sample", action="store_true", help="sample actions instead of the Gaussian mean")
    e.add_argument(
        "--device",
        choices=("cpu", "cuda", "auto"),
        help="evaluate on this device instead of the run's train.device (e.g. a CUDA run on a CPU machine)",
    )
    e.add_argument("--output", help="metrics JSON path (default: RUN/eval-<M>agents.json)")
    e.add_argument(
        "--team",
        dest="teams",
        action="append",
        default=[],
        metavar="NODE_TYPE=SOURCE",
        help="play NODE_TYPE with the policy of another run (SOURCE a run directory) or with the env's scripted "
        "policy (SOURCE 'scripted'), e.g. --team evader=runs/b (repeatable; docs/ppo.md, Teams)",
    )
    e.add_argument(
        "--option",
        dest="options",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an env option for this evaluation, e.g. --option evader_policy=ridge (repeatable)",
    )

    d = sub.add_parser("defaults", help="print every option with its default and documentation")
    d.add_argument("task", nargs="?", help="apply this task's preset")

    from .sweeps import register_commands  # sweep, summarize, evaluate-sweep, plot

    register_commands(sub)
    return p


def _lock(run_dir: str, stack: contextlib.ExitStack) -> None:
    """Hold ``run_dir/lock`` (the lock of sweep runs, :mod:`ppo.locks`) until ``stack`` closes.

    A live holder: :class:`RunLockedError` naming its pid. A lock whose process is gone is taken over.
    """
    path = os.path.join(run_dir, LOCK)
    if os.path.exists(path) and not lock_holder_alive(path):
        print(
            f"warning: {path}: taking over the lock of {describe_holder(read_lock(path))}, which is no longer running",
            file=sys.stderr,
        )
    try:
        stack.enter_context(holding_lock(path))
    except LockHeldError as e:
        raise RunLockedError(
            f"--out {run_dir}: another process trains this run ({describe_holder(e.holder)}, "
            f"lock file {path}); wait for it to finish or stop it"
        ) from None


def _checkpoint_kept(trainer: Any) -> str:
    from .train import CHECKPOINT

    path = trainer.path(CHECKPOINT)
    if os.path.exists(path):
        return f"the last good checkpoint ({path}) is kept; nothing after it was saved"
    return "no checkpoint was written yet (it stopped before the first one)"


def _train(args: argparse.Namespace) -> int:
    from .train import NonFiniteError, Trainer

    config = make_config(args.task, args.config, args.overrides)
    out = args.out or os.path.join("runs", f"{args.task}-{time.strftime('%Y%m%d-%H%M%S')}")
    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError(f"--out {out}: is a file, expected a run directory")
    try:
        trainer = Trainer(config, out)  # validates the whole config, env options included, then creates out
    except OSError as e:
        raise ConfigError(f"--out {out}: cannot create the run directory: {e.strerror}") from None
    with contextlib.ExitStack() as stack:
        _lock(out, stack)
        try:
            row = trainer.run(extend=args.extend)
        except NonFiniteError as e:
            print(f"error: training stopped: {e}; {_checkpoint_kept(trainer)}", file=sys.stderr)
            return 3
        except OSError as e:
            print(f"error: training stopped: {_os_error(e)}; {_checkpoint_kept(trainer)}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print(f"interrupted: {_checkpoint_kept(trainer)}; rerun the command to resume", file=sys.stderr)
            return 130
    summary = {k: v for k, v in row.items() if k.startswith("eval_") or k in ("iteration", "time", "agent_steps")}
    print(json.dumps({"run": out, **summary}, indent=2))
    print(
        f"\nResults are in {out}/: metrics.csv, learning_curve.png, eval_episode.png, checkpoint.pt "
        f"(TensorBoard: tensorboard --logdir {out}). Evaluate with: python -m ppo evaluate {out}"
    )
    return 0


def _key_values(items: Sequence[str], flag: str) -> dict[str, Any]:
    """``KEY=VALUE`` arguments as a dict (``--option`` values parsed as TOML values, bare words as strings)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{flag} {item!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip() if flag == "--team" else _parse_value(value.strip())
    return out


def _pit(args: argparse.Namespace) -> int:
    from .teams import pit

    result = pit(
        args.run,
        _key_values(args.teams, "--team"),
        _key_values(args.options, "--option"),
        num_agents=args.agents,
        episodes=args.episodes,
        device=args.device,
        deterministic=False if args.sample else None,
    )
    if args.output is None:
        tag = "_".join(f"{k}-{os.path.basename(os.path.normpath(v))}" for k, v in sorted(result["players"].items()))
        args.output = os.path.join(args.run, f"eval-{result['num_agents']}agents-{tag}.json")
    atomic_write_json(args.output, result)
    print(json.dumps(result, indent=2))
    print(describe_evaluation(result))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from .train import load_run

    if args.teams or args.options:
        return _pit(args)
    trainer = load_run(args.run, device=args.device)
    if args.sample:
        trainer.config.eval.deterministic = False
    try:
        result = trainer.evaluate(num_agents=args.agents, episodes=args.episodes)
    except ConfigError as e:
        if str(e).startswith("num_agents"):  # the env refused the swarm size
            raise ConfigError(f"--agents {args.agents}: {e}") from None
        raise
    result["checkpoint_iteration"] = trainer.iteration
    path = args.output or os.path.join(args.run, f"eval-{result['num_agents']}agents.json")
    atomic_write_json(path, result)
    print(json.dumps(result, indent=2))
    print(describe_evaluation(result))
    return 0


def describe_evaluation(result: dict[str, Any]) -> str:
    """Two lines of an evaluation (:meth:`ppo.Trainer.evaluate`): the circle-start trajectory and the
    random-start success rate with its interval."""
    name = result.get("success_name")
    circle = f"circle-start trajectory (1 trajectory): return {result['mean_return']:.4g}"
    if "final_mean_pairwise_distance" in result:
        circle += f", final mean pairwise distance {result['final_mean_pairwise_distance']:.4g} W"
    random = f"random starts ({result['random_episodes']} episodes): return {result['random_mean_return']:.4g}"
    if name is not None:
        circle += f", {name} {int(result[f'{name}_rate'])}"
        random += (
            f", {name} rate {result[f'random_{name}_rate']:.3f} "
            f"[{result[f'random_{name}_low']:.3f}, {result[f'random_{name}_high']:.3f}] "
            f"({result['confidence']:.0%} Wilson score interval)"
        )
    return circle + "\n" + random


def _os_error(e: OSError) -> str:
    """``path: reason`` of an OS error (``path -> other: reason`` for a rename)."""
    where = e.filename if e.filename2 is None else f"{e.filename} -> {e.filename2}"
    return f"{where}: {e.strerror or e}" if where is not None else str(e.strerror or e)


def _show_warning(message: Any, category: Any, filename: str, lineno: int, file: Any = None, line: Any = None) -> None:
    print(f"warning: {message}", file=sys.stderr)


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parser().parse_args(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            if hasattr(args, "func"):
                return args.func(args)
            if args.command == "train":
                return _train(args)
            if args.command == "evaluate":
                return _evaluate(args)
            print(config_to_toml(make_config(args.task)))
            return 0
        except InputError as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        except OSError as e:
            print(f"error: {_os_error(e)}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return 130
