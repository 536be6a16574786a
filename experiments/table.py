"""Markdown table of a sweep: mean +- standard error over seeds per group, and iterations to solve.

Reads ``SWEEP/summary.csv`` (``python -m ppo summarize SWEEP``) and each run's ``metrics.csv``.

    python experiments/table.py SWEEP --group-by policy.num_hops policy.latent_size \
        --metric eval_final_mean_pairwise_distance --solved-below 0.02

Columns: number of finished runs, the final value of ``--metric`` (mean +- s.e.), the first
evaluated iteration where it is <= ``--solved-below`` (mean over the runs that got there, and how
many did), and the training wall time per run (mean +- s.e.).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import statistics
from collections import defaultdict


def mean_se(values: list[float]) -> str:
    if not values:
        return "-"
    m = statistics.fmean(values)
    if len(values) < 2:
        return f"{m:.4g}"
    se = statistics.stdev(values) / math.sqrt(len(values))
    return f"{m:.4g} +- {se:.2g}"


def first_solved(run_dir: str, metric: str, threshold: float) -> float | None:
    path = os.path.join(run_dir, "metrics.csv")
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            value = row.get(metric)
            if value not in (None, "") and float(value) <= threshold:
                return float(row["iteration"])
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep")
    parser.add_argument("--group-by", nargs="+", required=True)
    parser.add_argument("--metric", default="eval_final_mean_pairwise_distance")
    parser.add_argument("--solved-below", type=float, default=0.02)
    args = parser.parse_args()

    with open(os.path.join(args.sweep, "summary.csv"), newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["status"] == "done"]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[tuple(r[k] for k in args.group_by)].append(r)

    def order(key: tuple) -> tuple:
        return tuple(float(k) if k.replace(".", "", 1).isdigit() else k for k in key)

    names = [k.split(".")[-1] for k in args.group_by]
    print("| " + " | ".join(names) + f" | runs | final {args.metric} | iterations to <= {args.solved_below} (runs) | wall s per run |")
    print("|" + "---|" * (len(names) + 4))
    for key in sorted(groups, key=order):
        runs = groups[key]
        finals = [float(r[args.metric]) for r in runs if r.get(args.metric)]
        solved = [s for s in (first_solved(r["run_dir"], args.metric, args.solved_below) for r in runs) if s is not None]
        walls = [float(r["wall_s"]) for r in runs if r.get("wall_s")]
        print("| " + " | ".join(key) + f" | {len(runs)} | {mean_se(finals)} | "
              f"{mean_se(solved)} ({len(solved)}/{len(runs)}) | {mean_se(walls)} |")


if __name__ == "__main__":
    main()
