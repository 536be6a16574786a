"""Per-seed CSV of the PPO vs TRL-W2 pursuit comparison (docs/results.md, "Trust Region Layers").

    python experiments/trl_pursuit_seeds.py /work/runs/h13trl/on /work/runs/h13trl/bare \\
        --csv docs/results_trl_pursuit_seeds.csv
    python experiments/trl_pursuit_seeds.py /work/runs/trlproj/projections/on /work/runs/trlproj/seeds6-10/on \\
        --csv docs/results_trl_pursuit_seeds.csv --update

One row per finished run of each sweep (``SWEEP/summary.csv``, via ``experiments/table.py --seeds-csv``),
with the sweep's directory name as ``optimizations`` (``on`` / ``bare``), ``first_training_catch``: the
first iteration of the run's ``metrics.csv`` in which a training episode ended in a catch (empty: never),
and, for TRL runs, the fraction of samples whose mean (``mean_projected_*``) or std (``cov_projected_*``)
the layer moved onto its bound: the average over the run's iterations and the largest iteration's value,
and the largest logged covariance distance ``cov_distance_max`` (empty for PPO). ``eval_capture_rate_it20``:
the circle-start capture of the policy evaluated at iteration 20 (the specs' halfway evaluation; empty if
none). ``--update`` keeps the rows of the existing ``--csv`` that the given sweeps do not replace (same
``optimizations``, ``algo``, ``seed``), so sweeps run later extend the published CSV (their new columns
are empty in the older rows).

    python experiments/trl_pursuit_seeds.py --counts --csv docs/results_trl_pursuit_seeds.csv

``--counts`` writes nothing: it reads ``--csv`` and prints, per ``optimizations`` and ``algo``, how many runs
caught in training (and their first-catch iterations) and how many final policies caught from the circle
start, with Fisher's exact test of each count against PPO's in the same ``optimizations`` (two-sided, and
one-sided for "more than PPO"), and the IQM [95 % bootstrap interval] over all the group's runs of the
random-start capture rate and of the last iteration's training catch rate and return (``table.iqm_ci``).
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


def logged_at(run_dir: str, metric: str, iteration: int) -> object:
    """``metric`` at ``iteration`` of ``run_dir/metrics.csv`` as a float (``""``: not logged there)."""
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        for row in csv.DictReader(f):
            if int(float(row["iteration"])) == iteration and row.get(metric) not in (None, ""):
                return float(row[metric])
    return ""


def projected_fractions(run_dir: str) -> dict[str, object]:
    """Average and largest ``mean_projected`` / ``cov_projected`` over ``run_dir/metrics.csv``'s iterations.

    Keys ``{mean,cov}_projected_{avg,max}`` and ``cov_distance_max`` (the largest per-iteration mean covariance
    distance, to set against ``algo.cov_bound``); a value is ``""`` where the run logged none (PPO).
    """
    values: dict[str, list[float]] = {"mean_projected": [], "cov_projected": [], "cov_distance": []}
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        for row in csv.DictReader(f):
            for key, column in values.items():
                if row.get(key) not in (None, ""):
                    column.append(float(row[key]))
    out: dict[str, object] = {}
    for key in ("mean_projected", "cov_projected"):
        column = values[key]
        out[f"{key}_avg"] = sum(column) / len(column) if column else ""
        out[f"{key}_max"] = max(column) if column else ""
    out["cov_distance_max"] = max(values["cov_distance"]) if values["cov_distance"] else ""
    return out


def counts(rows: list[dict]) -> list[str]:
    """Markdown lines: per (optimizations, algo) the exploration counts of :func:`main`'s ``--counts``."""
    from scipy.stats import fisher_exact

    groups: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["optimizations"], row["algo"]), []).append(row)

    def tally(group: list[dict]) -> tuple[int, int, list[int]]:
        firsts = sorted(int(r["first_training_catch"]) for r in group if r["first_training_catch"] != "")
        circle = sum(float(r["eval_capture_rate"]) > 0 for r in group)
        return len(firsts), circle, firsts

    head = "| optimizations | algo | runs | caught in training (first catch) | p vs PPO | circle start | p vs PPO |"
    lines = [head + " capture rate, random starts | training catch rate, last it. | training return, last it. |"]
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for (opt, algo), group in groups.items():
        n, (caught, circle, firsts) = len(group), tally(group)
        cells = [f"{caught}/{n} ({', '.join(map(str, firsts)) or '-'})", "", f"{circle}/{n}", ""]
        base = groups.get((opt, "ppo"))
        if base is not None and algo != "ppo":
            m, (b_caught, b_circle, _) = len(base), tally(base)
            for i, (k, b) in ((1, (caught, b_caught)), (3, (circle, b_circle))):
                table_2x2 = [[k, n - k], [b, m - b]]
                two = fisher_exact(table_2x2)[1]
                one = fisher_exact(table_2x2, alternative="greater")[1]
                cells[i] = f"{two:.3g} (one-sided {one:.3g})"
        for column in ("eval_random_capture_rate", "final_episode_caught", "final_episode_return"):
            cells.append(table.iqm_ci([float(r[column]) for r in group if r.get(column) not in (None, "")]))
        lines.append(f"| {opt} | {algo} | {n} | " + " | ".join(cells) + " |")
    return lines


def _key(row: dict) -> tuple[str, str, str]:
    return (str(row["optimizations"]), str(row["algo"]), str(row["seed"]))


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweeps", nargs="*")
    parser.add_argument("--csv", required=True)
    parser.add_argument("--update", action="store_true", help="keep the rows of --csv the sweeps do not replace")
    parser.add_argument("--counts", action="store_true", help="print the exploration counts of --csv, write nothing")
    args = parser.parse_args(argv)
    if args.counts:
        with open(args.csv, newline="") as f:
            print("\n".join(counts(list(csv.DictReader(f)))))
        return
    if not args.sweeps:
        parser.error("sweeps: at least one sweep directory (or --counts)")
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
                            **projected_fractions(run_dirs[(row["algo"], row["seed"])]),
                            "eval_capture_rate_it20": logged_at(
                                run_dirs[(row["algo"], row["seed"])], "eval_capture_rate", 20
                            ),
                        }
                    )
    if not out:
        raise SystemExit(f"sweeps: no finished run in {args.sweeps}")
    fieldnames = list(out[0])
    if args.update:
        with open(args.csv, newline="") as f:
            reader = csv.DictReader(f)
            old = list(reader)
            fieldnames = list(reader.fieldnames or []) + [c for c in fieldnames if c not in (reader.fieldnames or [])]
        new_keys = {_key(r) for r in out}
        out = [r for r in old if _key(r) not in new_keys] + out
    with open(args.csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fieldnames, lineterminator="\n", restval="")
        writer.writeheader()
        writer.writerows(out)


if __name__ == "__main__":
    main()
