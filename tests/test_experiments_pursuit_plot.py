"""experiments/plot_pursuit_ma_envs.py: the curve CSV and the final table of docs/results.md, from hand-made runs."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIELDS = [
    "iteration",
    "agent_steps",
    "episode_return",
    "eval_random_mean_return",
    "eval_random_capture_rate",
    "eval_random_capture_low",
    "eval_random_capture_high",
    "eval_random_mean_capture_time",
]


def _module():
    spec = importlib.util.spec_from_file_location("plot_pursuit", ROOT / "experiments" / "plot_pursuit_ma_envs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(tmp_path: Path, name: str, final_return: float, capture: float) -> str:
    run = tmp_path / name
    run.mkdir()
    rows = [
        [1, 100, -200.0, "", "", "", "", ""],
        [2, 200, "", -150.0, 0.0, 0.0, 0.05, "nan"],  # an earlier evaluation: not the final one
        [3, 300, -90.0, final_return, capture, capture / 2, min(1.0, capture + 0.1), 300.0],
        [4, 400, -80.0, "", "", "", "", ""],  # a last row without an evaluation
    ]
    with open(run / "metrics.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(FIELDS)
        writer.writerows(rows)
    return str(run)


def test_final_table_reads_each_runs_last_evaluation_and_their_iqm(tmp_path, capsys):
    module = _module()
    runs = [_run(tmp_path, f"seed{k}", r, c) for k, (r, c) in enumerate([(-20.0, 0.5), (-40.0, 0.25), (-10.0, 1.0)])]
    module.print_final_table(runs)
    out = capsys.readouterr().out
    assert "| seed0 | 0.0 M | -20.0 | 50.0 % [25.0, 60.0] | 300 |" in out
    assert "| seed2 | 0.0 M | -10.0 | 100.0 % [50.0, 100.0] | 300 |" in out
    # the IQM of three values weighs the middle one most: between the extremes, not their mean
    line = next(x for x in out.splitlines() if x.startswith("- IQM of eval_random_mean_return"))
    iqm = float(line.split(": ")[1].split(" ")[0])
    assert -40.0 < iqm < -10.0


def test_final_table_of_a_run_without_evaluation_stops_with_one_line(tmp_path):
    module = _module()
    run = tmp_path / "bare"
    run.mkdir()
    (run / "metrics.csv").write_text("iteration,agent_steps,episode_return\n1,100,-200.0\n")
    with pytest.raises(SystemExit, match="has no random-start evaluation"):
        module.print_final_table([str(run)])


def test_curves_csv_has_one_row_per_logged_iteration_of_every_run(tmp_path):
    module = _module()
    runs = [_run(tmp_path, "a", -20.0, 0.5), _run(tmp_path, "b", -30.0, 0.25)]
    out = tmp_path / "curves.csv"
    module.write_curves(runs, str(out))
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["run"], r["iteration"]) for r in rows] == [(n, str(i)) for n in "ab" for i in range(1, 5)]
    assert rows[2]["eval_random_mean_return"] == "-20.0" and rows[6]["eval_random_capture_rate"] == "0.25"
