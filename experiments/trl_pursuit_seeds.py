"""Per-seed CSV of the PPO vs TRL-W2 pursuit comparison (docs/results.md, "Trust Region Layers").

    python experiments/trl_pursuit_seeds.py /work/runs/h13trl/on /work/runs/h13trl/bare \\
        --csv docs/results_trl_pursuit_seeds.csv

One row per finished run of each sweep (``SWEEP/summary.csv``, via ``experiments/table.py --seeds-csv``),
with the sweep's directory name as ``optimizations`` (``on`` / ``bare``) and ``first_training_catch``: the
first iteration of the run's ``metrics.csv`` in which a training episode ended in a catch (empty: never).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import os
import sys
import tempfile
from pathlib import Path
from typing import Optional

sys.path.insert(0, str(Path(__file__).resolve().parent))

import table  # noqa: E402

COLUMNS = ["eval_random_capture_rate", "eval_random_capture_low", "eval_random_capture_high", "eval_capture_rate"]
COLUMNS += ["final_episode_caught", "final_episode_return", "final_mean_projected"]


def first_training_catch(run_dir: str) -> Optional[float]:
    """The first iteration with ``episode_caught > 0`` in ``run_dir/metrics.csv`` (None: never)."""
    return table.first_solved(run_dir, "episode_caught", lambda v: v > 0)


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweeps", nargs="+")
    parser.add_argument("--csv", required=True)
    args = parser.parse_args(argv)
    out: list[dict] = []
    for sweep in args.sweeps:
        with open(os.path.join(sweep, "summary.csv"), newline="") as f:
            run_dirs = {(r["algo"], r["seed"]): r["run_dir"] for r in csv.DictReader(f) if r["status"] == "done"}
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "seeds.csv")
            with contextlib.redirect_stdout(io.StringIO()):
                table.main(
                    [sweep, "--group-by", "algo", "--metric", COLUMNS[0], "--columns", *COLUMNS[1:]]
                    + ["--no-solved", "--seeds-csv", path]
                )
            with open(path, newline="") as f:
                for row in csv.DictReader(f):
                    first = first_training_catch(run_dirs[(row["algo"], row["seed"])])
                    out.append(
                        {
                            "optimizations": os.path.basename(os.path.normpath(sweep)),
                            **row,
                            "first_training_catch": "" if first is None else int(first),
                        }
                    )
    with open(args.csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(out[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(out)


if __name__ == "__main__":
    main()
