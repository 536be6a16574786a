"""The sweep commands of ``python -m ppo``: ``sweep``, ``summarize``, ``evaluate-sweep``, ``plot``.

::

    sweep SPEC.toml [--out DIR] [--workers W] [--backend local|slurm] [--partition P] [--time-min M]
                    [--cpus-per-task C] [--mem-gb G] [--array-parallelism A] [--no-wait] [--dry-run]
    summarize SWEEP [--out F.csv] [--agents 5,10,20 [--episodes K]]
    evaluate-sweep SWEEP --agents 5,10,20 [--episodes K]
    plot SWEEP --y METRIC [--x iteration] --group-by KEY [...] [--panel-by KEY] [--filter KEY=VALUE ...] [--out F.png]
    plot SWEEP --episodes RUN [RUN ...] [--agents M] [--start circle|random] [--out F.png]

Exit codes: 0 every run done, 1 bad spec or arguments, 2 some runs failed or are not finished,
130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any, Callable, Optional, Sequence

from ..arguments import non_negative_int, positive_float, positive_int
from .evaluations import evaluate_sweep
from .layout import is_done
from .plots import parse_filters, plot_episodes, plot_sweep
from .runner import run_sweep
from .spec import SpecError, expand_spec, load_spec
from .summary import aggregate_path, write_summary

__all__ = ["main", "register_commands"]


def _agents(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected agent counts like 5,10,20, got {text!r}") from None
    if not values or any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive agent counts like 5,10,20, got {text!r}")
    return values


def _guard(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    def wrapped(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except (ValueError, OSError) as e:  # SpecError and ConfigError are ValueErrors; OSError names its file
            print(f"error: {e}", file=sys.stderr)
            return 1

    wrapped.__name__ = fn.__name__
    return wrapped


@_guard
def _cmd_sweep(args: argparse.Namespace) -> int:
    if args.dry_run:
        spec = load_spec(args.spec)
        plans = expand_spec(spec, args.out)
        for p in plans:
            print(p.run_dir, "(done)" if is_done(p.run_dir) else "")
        print(f"{len(plans)} runs")
        return 0
    slurm = {
        "partition": args.partition,
        "time_min": args.time_min,
        "cpus_per_task": args.cpus_per_task,
        "mem_gb": args.mem_gb,
        "array_parallelism": args.array_parallelism,
        "cluster": args.cluster,
    }
    try:
        result = run_sweep(
            args.spec,
            out=args.out,
            workers=args.workers,
            backend=args.backend,
            slurm=slurm,
            wait=not args.no_wait,
            progress=not args.no_progress,
        )
    except KeyboardInterrupt:
        print(
            "interrupted: rerun the same command to resume (finished runs are kept, the others continue "
            "from their last checkpoint)",
            file=sys.stderr,
        )
        return 130
    return 0 if all(r["status"] == "done" for r in result["runs"]) else 2


@_guard
def _cmd_summarize(args: argparse.Namespace) -> int:
    if args.agents:
        evaluate_sweep(args.sweep, args.agents, episodes=args.episodes)
    path = write_summary(args.sweep, args.out, agents=args.agents, episodes=args.episodes)
    print(path)
    print(aggregate_path(path))
    return 0


@_guard
def _cmd_evaluate(args: argparse.Namespace) -> int:
    counts = evaluate_sweep(args.sweep, args.agents, episodes=args.episodes)
    path = write_summary(args.sweep, agents=args.agents, episodes=args.episodes)
    print(
        f"evaluated {counts['computed']} (cached {counts['cached']}, skipped unfinished {counts['unfinished']}); "
        f"summary: {path}"
    )
    return 0


@_guard
def _cmd_plot(args: argparse.Namespace) -> int:
    if args.episodes:
        path = plot_episodes(
            args.sweep, args.episodes, out=args.out, num_agents=args.agents, start=args.start or "circle"
        )
    else:
        if not args.y or not args.group_by:
            raise SpecError("plot: give --y METRIC and --group-by KEY (or --episodes RUN ...)")
        path = plot_sweep(
            args.sweep,
            y=args.y,
            x=args.x,
            group_by=args.group_by,
            filters=parse_filters(args.filter),
            out=args.out,
            include_partial=args.include_partial,
            panel_by=args.panel_by,
        )
    print(path)
    return 0


def register_commands(subparsers: Any) -> None:
    """Add ``sweep``, ``summarize``, ``evaluate-sweep`` and ``plot`` to ``python -m ppo``'s subparsers.

    Each subcommand sets ``func`` (``args.func(args)`` returns the exit code).
    """
    s = subparsers.add_parser("sweep", help="run (or resume) a sweep of configs x seeds from a spec TOML")
    s.add_argument("spec", help="sweep spec TOML (see docs/ppo.md#sweeps and experiments/)")
    s.add_argument("--out", help="sweep directory (default: runs/<spec name>/ next to the spec)")
    s.add_argument(
        "--workers",
        type=non_negative_int,
        default=max(1, (os.cpu_count() or 2) // 2),
        help="runs at once, local backend (0: in this process; default: half the CPU cores)",
    )
    s.add_argument("--backend", choices=("local", "slurm"), default="local")
    s.add_argument("--partition", help="slurm: partition")
    s.add_argument(
        "--time-min",
        type=positive_int,
        default=60,
        help="slurm: time limit per job in minutes (jobs at the limit are requeued and resume)",
    )
    s.add_argument("--cpus-per-task", type=positive_int, default=1, help="slurm: CPUs (and torch threads) per run")
    s.add_argument("--mem-gb", type=positive_float, default=4, help="slurm: memory per run")
    s.add_argument(
        "--array-parallelism", type=positive_int, default=64, help="slurm: jobs of the array running at once"
    )
    s.add_argument("--cluster", default=None, help=argparse.SUPPRESS)  # submitit cluster (tests: local)
    s.add_argument("--no-wait", action="store_true", help="slurm: submit and return")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.add_argument("--dry-run", action="store_true", help="list the run directories and stop")
    s.set_defaults(func=_cmd_sweep)

    def eval_options(p: argparse.ArgumentParser, required: bool) -> None:
        p.add_argument(
            "--agents",
            type=_agents,
            required=required,
            help="evaluate every finished run on these agent counts, e.g. 5,10,20",
        )
        p.add_argument(
            "--episodes",
            type=positive_int,
            help="random-start evaluation episodes (default: eval.episodes of each run)",
        )

    m = subparsers.add_parser(
        "summarize",
        help="write SWEEP/summary.csv (grid values and final metrics per run, i.e. per seed) and "
        "SWEEP/aggregate.csv (IQM and stratified bootstrap interval over the seeds of each grid point)",
    )
    m.add_argument("sweep", help="sweep directory")
    m.add_argument("--out", help="CSV path (default: SWEEP/summary.csv)")
    eval_options(m, required=False)
    m.set_defaults(func=_cmd_summarize)

    e = subparsers.add_parser("evaluate-sweep", help="evaluate every finished run on several agent counts (cached)")
    e.add_argument("sweep", help="sweep directory")
    eval_options(e, required=True)
    e.set_defaults(func=_cmd_evaluate)

    p = subparsers.add_parser(
        "plot", help="learning curves per group (IQM over runs, bootstrap-interval band), or example episodes"
    )
    p.add_argument("sweep", help="sweep directory")
    p.add_argument("--y", help="metric column of metrics.csv, e.g. eval_final_reward")
    p.add_argument("--x", default="iteration", help="x column (default: iteration)")
    p.add_argument(
        "--group-by",
        action="append",
        default=[],
        metavar="KEY",
        help="grid key (full or its label) whose values are the curves; repeat for side-by-side panels",
    )
    p.add_argument(
        "--panel-by",
        metavar="KEY",
        help="one panel per value of this grid key, each with the curves of the one --group-by key",
    )
    p.add_argument(
        "--filter",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="keep runs with this grid value (repeatable; the same key twice: either value)",
    )
    p.add_argument("--include-partial", action="store_true", help="also plot unfinished runs")
    p.add_argument("--episodes", nargs="+", metavar="RUN", help="draw one evaluation episode of each of these runs")
    p.add_argument("--agents", type=positive_int, help="--episodes: number of agents (default: as trained)")
    p.add_argument("--start", choices=("circle", "random"), help="--episodes: start formation (default: circle)")
    p.add_argument("--out", help="PNG path (default: in SWEEP)")
    p.set_defaults(func=_cmd_plot)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m ppo.sweeps sweep|summarize|evaluate-sweep|plot ...`` (the same commands as ``python -m ppo``)."""
    parser = argparse.ArgumentParser(prog="python -m ppo.sweeps", description="sweeps of ppo runs")
    register_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)
