"""The rendezvous proof of concept under the evaluation protocol, over seeds (docs/results.md).

Trains (or resumes; a finished run is skipped) ``python -m ppo train rendezvous --out PREFIX-sN --set
train.seed=N`` for every seed, then reads the last evaluation of each run (the one at its final
checkpoint) and writes one CSV row per seed: the circle-start trajectory (one deterministic
trajectory: final mean pairwise distance, success 0/1) and the random-start set (``eval.episodes``
episodes from the fixed starts of ``eval.seed``: success rate with its Wilson interval). It prints that
table and the interquartile mean of the random-start success rate over the seeds with its stratified
bootstrap interval (:func:`ppo.statistics.aggregate_runs`).

    python experiments/evaluation_protocol_poc.py --runs /work/runs/evalproto-poc --seeds 1 2 3 4 5 \\
        --csv docs/results_poc_seeds.csv [--set train.stop_metric='""']
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
from pathlib import Path
from typing import Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ppo.statistics import aggregate_runs  # noqa: E402

#: (CSV column, metrics.csv column of the final evaluation)
COLUMNS = (
    ("iteration", "iteration"),
    ("agent_steps", "agent_steps"),
    ("train_s", "time"),
    ("circle_final_mean_pairwise_distance", "eval_final_mean_pairwise_distance"),
    ("circle_success", "eval_success"),
    ("random_success_rate", "eval_random_success_rate"),
    ("random_success_low", "eval_random_success_low"),
    ("random_success_high", "eval_random_success_high"),
    ("random_final_mean_pairwise_distance", "eval_random_final_mean_pairwise_distance"),
)


def final_evaluation(run_dir: str) -> dict[str, str]:
    """The last metrics.csv row of ``run_dir`` that has an evaluation."""
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("eval_random_success_rate")]
    if not rows:
        raise SystemExit(f"{run_dir}/metrics.csv: no evaluation with eval_random_success_rate (an older run?)")
    return rows[-1]


def random_episodes(run_dir: str) -> int:
    import tomllib

    with open(os.path.join(run_dir, "config.toml"), "rb") as f:
        return int(tomllib.load(f)["eval"]["episodes"])


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", required=True, help="run directory prefix: PREFIX-s<seed>")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--no-train", action="store_true", help="only read the runs")
    parser.add_argument("--csv", help="per-seed CSV path")
    args = parser.parse_args(argv)
    rows = []
    for seed in args.seeds:
        run = f"{args.runs}-s{seed}"
        if not args.no_train:
            command = [sys.executable, "-m", "ppo", "train", "rendezvous", "--out", run, "--set", f"train.seed={seed}"]
            command += ["--set", "train.progress=false"] + [x for o in args.overrides for x in ("--set", o)]
            subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
        last = final_evaluation(run)
        row = {"seed": seed, "random_episodes": random_episodes(run)}
        row.update({name: float(last[column]) for name, column in COLUMNS})
        rows.append(row)
    fields = ["seed", "random_episodes", *(name for name, _ in COLUMNS)]
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields, lineterminator="\n")
            writer.writeheader()
            for row in rows:
                writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    header = (
        "| seed | iterations | train s | circle: final distance / W | circle: success | random starts: success rate"
    )
    print(header + " [95 % Wilson] |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['seed']} | {r['iteration']:.0f} | {r['train_s']:.0f} "
            f"| {r['circle_final_mean_pairwise_distance']:.4f} | {r['circle_success']:.0f} "
            f"| {r['random_success_rate']:.3f} [{r['random_success_low']:.3f}, {r['random_success_high']:.3f}] ({r['random_episodes']} episodes) |"
        )
    a = aggregate_runs([r["random_success_rate"] for r in rows])
    print(
        f"\nrandom-start success rate over {len(rows)} seeds: IQM {a['iqm']:.3f}, "
        f"95 % stratified bootstrap interval [{a['iqm_low']:.3f}, {a['iqm_high']:.3f}]"
    )


if __name__ == "__main__":
    main()
