"""Markdown table of a sweep: IQM [95 % bootstrap interval] over seeds per group, and iterations to solve.

Reads ``SWEEP/summary.csv`` (``python -m ppo summarize SWEEP``) and each run's ``metrics.csv``.

    python experiments/table.py SWEEP --group-by policy.num_hops policy.latent_size \\
        --metric eval_final_mean_pairwise_distance --solved-below 0.02
    python experiments/table.py SWEEP --group-by env.num_agents policy.num_hops \\
        --metric eval_n5_final_mean_pairwise_distance \\
        --columns eval_n10_final_mean_pairwise_distance eval_n20_final_mean_pairwise_distance --solved-below 0.02
    python experiments/table.py SWEEP --group-by policy.num_hops --metric eval_capture_rate --solved-above 1.0

Columns: number of finished runs, the final value of ``--metric`` and of each ``--columns`` entry,
the first evaluated iteration where ``--metric`` is <= ``--solved-below`` (or >= ``--solved-above``;
over the runs that got there, and how many did; only for metrics that are logged per iteration in
metrics.csv), and the training wall time per run. Every cell aggregates over the runs (seeds) of its
group: ``--aggregate iqm`` (default) is the interquartile mean with its 95 % percentile bootstrap
interval over the runs (``ppo.statistics.aggregate_runs``, Agarwal et al. 2021), ``iqm [low, high]``;
``--aggregate mean`` is the mean +- standard error. One run: its value.
``--no-solved`` leaves that column out. ``--where KEY=VALUE`` keeps only the runs with that summary value (repeatable).
``--seeds-csv PATH`` also writes the per-seed values behind the table (one row per finished run: the
``--group-by`` keys, ``seed``, ``--metric``, each ``--columns`` entry and ``wall_s``), the CSV that
docs/ publishes next to each table.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Callable, Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ppo.statistics import aggregate_runs  # noqa: E402


def iqm_ci(values: list[float]) -> str:
    """``iqm [low, high]`` over the runs (one run: its value; none: ``-``)."""
    if not values:
        return "-"
    if len(values) < 2:
        return f"{values[0]:.4g}"
    a = aggregate_runs(values)
    return f"{a['iqm']:.4g} [{a['iqm_low']:.4g}, {a['iqm_high']:.4g}]"


def mean_se(values: list[float]) -> str:
    if not values:
        return "-"
    m = statistics.fmean(values)
    if len(values) < 2:
        return f"{m:.4g}"
    se = statistics.stdev(values) / math.sqrt(len(values))
    return f"{m:.4g} +- {se:.2g}"


def first_solved(run_dir: str, metric: str, solved: Callable[[float], bool]) -> Optional[float]:
    """The first iteration of ``run_dir/metrics.csv`` whose ``metric`` satisfies ``solved`` (None: never)."""
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        for row in csv.DictReader(f):
            value = row.get(metric)
            if value not in (None, "") and solved(float(value)):
                return float(row["iteration"])
    return None


def _order(key: tuple) -> tuple:
    return tuple((0, float(k)) if k.replace(".", "", 1).isdigit() else (1, k) for k in key)


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep")
    parser.add_argument("--group-by", nargs="+", required=True)
    parser.add_argument("--metric", default="eval_final_mean_pairwise_distance")
    parser.add_argument("--columns", nargs="*", default=[], help="more final metrics to show (mean +- s.e.)")
    threshold = parser.add_mutually_exclusive_group()
    threshold.add_argument("--solved-below", type=float, default=None)
    threshold.add_argument("--solved-above", type=float, default=None)
    threshold.add_argument("--no-solved", action="store_true", help="leave out the iterations-to-solve column")
    parser.add_argument("--where", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--seeds-csv", metavar="PATH", help="also write the per-seed values of the table here")
    parser.add_argument(
        "--aggregate",
        choices=("iqm", "mean"),
        default="iqm",
        help="over the seeds of a group: IQM [95 %% bootstrap interval] (default) or mean +- s.e.",
    )
    args = parser.parse_args(argv)
    cell = iqm_ci if args.aggregate == "iqm" else mean_se
    if args.solved_below is None and args.solved_above is None and not args.no_solved:
        args.solved_below = 0.02

    summary = os.path.join(args.sweep, "summary.csv")
    if not os.path.isfile(summary):
        parser.error(f"{summary}: no such file (write it with: python -m ppo summarize {args.sweep})")
    with open(summary, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["status"] == "done"]
    for condition in args.where:
        key, _, value = condition.partition("=")
        if key not in (rows[0] if rows else {}):
            parser.error(f"--where {condition}: no column {key!r} in the summary")
        rows = [r for r in rows if r[key] == value]
    for key in args.group_by + [args.metric] + args.columns:
        if rows and key not in rows[0]:
            parser.error(f"{key}: no such column in {args.sweep}/summary.csv")
    if args.seeds_csv:
        fields = list(dict.fromkeys(args.group_by + ["seed", args.metric] + args.columns + ["wall_s"]))
        ordered = sorted(rows, key=lambda r: _order(tuple(r[k] for k in args.group_by) + (r.get("seed", ""),)))
        with open(args.seeds_csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore", lineterminator="\n")
            writer.writeheader()
            writer.writerows(ordered)
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[tuple(r[k] for k in args.group_by)].append(r)

    if args.solved_above is not None:
        bound, solved = f">= {args.solved_above}", (lambda v: v >= args.solved_above)
    elif args.solved_below is not None:
        bound, solved = f"<= {args.solved_below}", (lambda v: v <= args.solved_below)
    else:
        bound, solved = None, None
    metrics = [args.metric] + args.columns
    names = [k.split(".")[-1] for k in args.group_by]
    solved_header = f" | iterations to {bound} (runs)" if bound else ""
    print(
        "| "
        + " | ".join(names)
        + " | runs | "
        + " | ".join(f"final {m}" for m in metrics)
        + solved_header
        + " | wall s per run |"
    )
    print("|" + "---|" * (len(names) + len(metrics) + (3 if bound else 2)))
    for key in sorted(groups, key=_order):
        runs = groups[key]
        finals = [cell([float(r[m]) for r in runs if r.get(m)]) for m in metrics]
        solved_cell = ""
        if solved is not None:
            reached = [s for s in (first_solved(r["run_dir"], args.metric, solved) for r in runs) if s is not None]
            solved_cell = f" | {cell(reached)} ({len(reached)}/{len(runs)})"
        walls = [float(r["wall_s"]) for r in runs if r.get("wall_s")]
        print("| " + " | ".join(key) + f" | {len(runs)} | " + " | ".join(finals) + solved_cell + f" | {cell(walls)} |")


if __name__ == "__main__":
    main()
