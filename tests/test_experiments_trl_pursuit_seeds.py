"""experiments/trl_pursuit_seeds.py: the per-seed CSV of the TRL pursuit comparison, from hand-made sweeps."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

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
