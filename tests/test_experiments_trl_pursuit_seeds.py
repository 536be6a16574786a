"""experiments/trl_pursuit_seeds.py: the per-seed CSV of the TRL pursuit comparison, from hand-made sweeps."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("trl_pursuit_seeds", ROOT / "experiments" / "trl_pursuit_seeds.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _sweep(root: Path, name: str, caught: dict[tuple[str, int], list[float]]) -> Path:
    sweep = root / name
    sweep.mkdir()
    runs = []
    for (algo, seed), curve in caught.items():
        run_dir = sweep / f"algo={algo}_seed={seed}"
        run_dir.mkdir()
        _write_csv(run_dir / "metrics.csv", [{"iteration": i + 1, "episode_caught": c} for i, c in enumerate(curve)])
        row = {"status": "done", "run_dir": str(run_dir), "algo": algo, "seed": seed, "wall_s": 5.0}
        row.update({c: 0.5 for c in _module().COLUMNS})
        runs.append(row)
    _write_csv(sweep / "summary.csv", runs)
    return sweep


def test_rows_per_run_with_sweep_name_and_first_training_catch(tmp_path: Path) -> None:
    on = _sweep(tmp_path, "on", {("ppo", 1): [0.0, 0.0, 0.25], ("trl-w2", 1): [0.0, 0.125, 0.5]})
    bare = _sweep(tmp_path, "bare", {("ppo", 1): [0.0, 0.0, 0.0]})
    out = tmp_path / "seeds.csv"
    _module().main([str(on), str(bare), "--csv", str(out)])
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["optimizations"], r["algo"], r["first_training_catch"]) for r in rows] == [
        ("on", "ppo", "3"),
        ("on", "trl-w2", "2"),
        ("bare", "ppo", ""),
    ]
    assert rows[0]["eval_random_capture_rate"] == "0.5"


def test_projected_fractions_average_and_max_empty_for_ppo(tmp_path: Path) -> None:
    trl = tmp_path / "trl"
    trl.mkdir()
    _write_csv(
        trl / "metrics.csv",
        [{"mean_projected": m, "cov_projected": 0.0, "cov_distance": m / 100} for m in (0.25, 0.05, 0.0)],
    )
    ppo = tmp_path / "ppo"
    ppo.mkdir()
    _write_csv(ppo / "metrics.csv", [{"iteration": 1, "episode_caught": 0.0}])
    assert _module().projected_fractions(str(trl)) == {
        "mean_projected_avg": pytest.approx(0.1),
        "mean_projected_max": 0.25,
        "cov_projected_avg": 0.0,
        "cov_projected_max": 0.0,
        "cov_distance_max": 0.0025,
    }
    assert set(_module().projected_fractions(str(ppo)).values()) == {""}


def test_update_keeps_the_rows_the_new_sweeps_do_not_replace(tmp_path: Path) -> None:
    out = tmp_path / "seeds.csv"
    _write_csv(
        out,
        [
            {"optimizations": "on", "algo": "ppo", "seed": 1, "first_training_catch": "9"},
            {"optimizations": "on", "algo": "trl-kl", "seed": 1, "first_training_catch": "9"},
        ],
    )
    later = tmp_path / "later"
    later.mkdir()
    on = _sweep(later, "on", {("trl-kl", 1): [0.0, 1.0], ("trl-kl", 2): [1.0]})
    _module().main([str(on), "--csv", str(out), "--update"])
    with open(out, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    assert reader.fieldnames[:4] == ["optimizations", "algo", "seed", "first_training_catch"]
    assert "mean_projected_avg" in reader.fieldnames
    assert [(r["algo"], r["seed"], r["first_training_catch"]) for r in rows] == [
        ("ppo", "1", "9"),
        ("trl-kl", "1", "2"),
        ("trl-kl", "2", "1"),
    ]
    assert rows[0]["mean_projected_avg"] == ""


def test_counts_with_fisher_against_ppo() -> None:
    def row(algo: str, seed: int, first: str, circle: float) -> dict:
        return {
            "optimizations": "on",
            "algo": algo,
            "seed": seed,
            "first_training_catch": first,
            "eval_capture_rate": circle,
            "eval_random_capture_rate": 0.0,
            "final_episode_caught": circle,
            "final_episode_return": -1.0,
        }

    rows = [row("ppo", s, "", 0.0) for s in range(3)] + [row("trl-w2", s, str(10 + s), 1.0) for s in range(3)]
    lines = _module().counts(rows)
    assert lines[2] == "| on | ppo | 3 | 0/3 (-) |  | 0/3 |  | 0 [0, 0] | 0 [0, 0] | -1 [-1, -1] |"
    # 3/3 against 0/3: two-sided p = 2 / C(6, 3) = 0.1, one-sided 0.05
    assert lines[3].startswith(
        "| on | trl-w2 | 3 | 3/3 (10, 11, 12) | 0.1 (one-sided 0.05) | 3/3 | 0.1 (one-sided 0.05) |"
    )
    assert lines[3].endswith("| 0 [0, 0] | 1 [1, 1] | -1 [-1, -1] |")


def test_logged_at_an_iteration(tmp_path: Path) -> None:
    _write_csv(
        tmp_path / "metrics.csv", [{"iteration": i, "eval_capture_rate": "1.0" if i == 2 else ""} for i in (1, 2)]
    )
    assert _module().logged_at(str(tmp_path), "eval_capture_rate", 2) == 1.0
    assert _module().logged_at(str(tmp_path), "eval_capture_rate", 1) == ""
