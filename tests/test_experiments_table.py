"""experiments/table.py: the markdown tables of docs/results.md, from a hand-made summary."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _table_module():
    spec = importlib.util.spec_from_file_location("experiments_table", ROOT / "experiments" / "table.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


@pytest.fixture
def sweep(tmp_path: Path) -> Path:
    runs = []
    # hops 1: distances per evaluation (iterations 10, 20) per seed; hops 2: one seed never solves
    curves = {("1", 0): [0.05, 0.01], ("1", 1): [0.015, 0.01], ("2", 0): [0.3, 0.2], ("2", 1): [0.01, 0.005]}
    for (hops, seed), curve in curves.items():
        run_dir = tmp_path / f"hops={hops}_seed={seed}"
        run_dir.mkdir()
        _write_csv(run_dir / "metrics.csv", [{"iteration": 10 * (i + 1), "eval_d": d} for i, d in enumerate(curve)])
        runs.append(
            {
                "status": "done",
                "run_dir": str(run_dir),
                "policy.num_hops": hops,
                "seed": seed,
                "eval_d": curve[-1],
                "eval_n5_d": 2 * curve[-1],
                "wall_s": 10.0 + seed,
            }
        )
    runs.append(
        {
            "status": "failed",
            "run_dir": "",
            "policy.num_hops": "1",
            "seed": 2,
            "eval_d": "",
            "eval_n5_d": "",
            "wall_s": "",
        }
    )
    _write_csv(tmp_path / "summary.csv", runs)
    return tmp_path


def test_table_means_errors_and_iterations_to_solve(sweep: Path, capsys) -> None:
    _table_module().main(
        [
            str(sweep),
            "--group-by",
            "policy.num_hops",
            "--metric",
            "eval_d",
            "--columns",
            "eval_n5_d",
            "--solved-below",
            "0.02",
            "--aggregate",
            "mean",
        ]
    )
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == (
        "| num_hops | runs | final eval_d | final eval_n5_d | iterations to <= 0.02 (runs) | wall s per run |"
    )
    # the failed run is left out; hops 1 solves at 20 and 10; hops 2 only seed 1 at 10
    assert lines[2] == "| 1 | 2 | 0.01 +- 0 | 0.02 +- 0 | 15 +- 5 (2/2) | 10.5 +- 0.5 |"
    assert lines[3] == "| 2 | 2 | 0.1025 +- 0.098 | 0.205 +- 0.2 | 10 (1/2) | 10.5 +- 0.5 |"


def test_table_solved_above_and_where(sweep: Path, capsys) -> None:
    _table_module().main(
        [
            str(sweep),
            "--group-by",
            "seed",
            "--metric",
            "eval_d",
            "--solved-above",
            "0.2",
            "--where",
            "policy.num_hops=2",
        ]
    )
    lines = capsys.readouterr().out.splitlines()
    assert lines[2] == "| 0 | 1 | 0.2 | 10 (1/1) | 10 |" and lines[3] == "| 1 | 1 | 0.005 | - (0/1) | 11 |"


def test_table_no_solved_column(sweep: Path, capsys) -> None:
    _table_module().main(
        [str(sweep), "--group-by", "policy.num_hops", "--metric", "eval_d", "--no-solved", "--aggregate", "mean"]
    )
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "| num_hops | runs | final eval_d | wall s per run |" and lines[1] == "|---|---|---|---|"
    assert lines[2] == "| 1 | 2 | 0.01 +- 0 | 10.5 +- 0.5 |"


def test_table_default_is_iqm_with_a_bootstrap_interval(sweep: Path, capsys) -> None:
    _table_module().main([str(sweep), "--group-by", "policy.num_hops", "--metric", "eval_d", "--no-solved"])
    lines = capsys.readouterr().out.splitlines()
    # two runs: the IQM is their mean, the bootstrap interval spans the two values
    assert lines[2] == "| 1 | 2 | 0.01 [0.01, 0.01] | 10.5 [10, 11] |"
    assert lines[3] == "| 2 | 2 | 0.1025 [0.005, 0.2] | 10.5 [10, 11] |"


def test_table_unknown_column_is_a_clear_error(sweep: Path, capsys) -> None:
    with pytest.raises(SystemExit):
        _table_module().main([str(sweep), "--group-by", "policy.num_hops", "--metric", "eval_missing"])
    assert "eval_missing: no such column" in capsys.readouterr().err


def test_table_writes_the_per_seed_values(sweep: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "seeds.csv"
    _table_module().main(
        [str(sweep), "--group-by", "policy.num_hops", "--metric", "eval_d", "--columns", "eval_n5_d"]
        + ["--no-solved", "--seeds-csv", str(out)]
    )
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["policy.num_hops", "seed", "eval_d", "eval_n5_d", "wall_s"]
    # the four finished runs (not the failed one), by group then seed
    assert [(r["policy.num_hops"], r["seed"], float(r["eval_d"])) for r in rows] == [
        ("1", "0", 0.01),
        ("1", "1", 0.01),
        ("2", "0", 0.2),
        ("2", "1", 0.005),
    ]


def test_a_sweep_without_summary_stops_with_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit):
        _table_module().main([str(tmp_path), "--group-by", "policy.num_hops"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "summary.csv: no such file" in err and "python -m ppo summarize" in err
