"""The rendezvous proof of concept under the evaluation protocol, over seeds (docs/results.md).

Trains (or resumes; a finished run is skipped) ``python -m ppo train rendezvous --out PREFIX-sN --set
train.seed=N`` for every seed, then reads the last evaluation of each run (the one at its final
checkpoint, recomputed: deterministic) and writes one CSV row per seed: the circle-start trajectory
(one deterministic trajectory: final mean pairwise distance, solved 0/1) and the random-start set
(``eval.episodes`` episodes from the fixed starts of ``eval.seed``: the solved rate, final mean
pairwise distance <= 0.02 W, with its Wilson interval). It prints that table and the interquartile
mean of the random-start solved rate over the seeds with its stratified
bootstrap interval (:func:`ppo.statistics.aggregate_runs`).

    python experiments/evaluation_protocol_poc.py --runs /work/runs/evalproto-poc --seeds 1 2 3 4 5 \\
        --csv docs/results_poc_seeds.csv [--set train.stop_metric='""']
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
from pathlib import Path
from typing import Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ppo import load_run  # noqa: E402
from ppo.statistics import aggregate_runs  # noqa: E402

#: (CSV column, key of the evaluation result)
COLUMNS = (
    ("circle_final_mean_pairwise_distance", "final_mean_pairwise_distance"),
    ("circle_solved", "solved_rate"),
    ("random_solved_rate", "random_solved_rate"),
    ("random_solved_low", "random_solved_low"),
    ("random_solved_high", "random_solved_high"),
    ("random_final_mean_pairwise_distance", "random_final_mean_pairwise_distance"),
)


def final_evaluation(run_dir: str) -> dict[str, float]:
    """The protocol's evaluation of the run's final checkpoint (deterministic: the same numbers as the
    run's last metrics.csv row), with its iteration, agent steps and training time."""
    trainer = load_run(run_dir)
    result = trainer.evaluate()
    row = {"iteration": trainer.iteration, "agent_steps": trainer.global_step * trainer.num_agents}
    row["train_s"] = round(trainer.elapsed, 1)
    row["random_episodes"] = result["random_episodes"]
    row.update({name: float(result[key]) for name, key in COLUMNS})
    return row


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
        rows.append({"seed": seed, **final_evaluation(run)})
    fields = list(rows[0])
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields, lineterminator="\n")
            writer.writeheader()
            for row in rows:
                writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    header = "| seed | iterations | train s | circle: final distance / W | circle: solved | random starts: solved rate"
    print(header + " [95 % Wilson] |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['seed']} | {r['iteration']:.0f} | {r['train_s']:.0f} "
            f"| {r['circle_final_mean_pairwise_distance']:.4f} | {r['circle_solved']:.0f} "
            f"| {r['random_solved_rate']:.3f} [{r['random_solved_low']:.3f}, {r['random_solved_high']:.3f}] "
            f"({r['random_episodes']} episodes) |"
        )
    a = aggregate_runs([r["random_solved_rate"] for r in rows])
    print(
        f"\nrandom-start solved rate over {len(rows)} seeds: IQM {a['iqm']:.3f}, "
        f"95 % stratified bootstrap interval [{a['iqm_low']:.3f}, {a['iqm_high']:.3f}]"
    )


if __name__ == "__main__":
    main()
