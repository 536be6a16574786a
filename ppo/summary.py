"""Sweep results: one CSV row per run, cached multi-agent-count evaluations, the end-of-sweep table.

- :func:`find_runs`: every run directory of a sweep (those holding ``sweep_run.json``) with its status;
- :func:`evaluate_sweep`: evaluate every finished run on several agent counts (thesis section 6.2),
  caching one JSON per run and setting (``RUN/sweep-eval-n<M>-<start>-<K>ep.json``) so that a rerun
  only evaluates what is new (or a run whose checkpoint changed);
- :func:`write_summary`: ``SWEEP/summary.csv`` (atomically) with the run directory, status, seed, the
  grid values, the final training metrics (``done.json``, else the last row of ``metrics.csv``) and
  the cached evaluations as ``eval_n<M>_<metric>`` columns (``eval_n<M>_<start>_<metric>`` for a start
  other than the run's ``eval.start``).
"""

from __future__ import annotations

import csv
import glob
import io
import json
import os
import re
from dataclasses import dataclass
from typing import Any, Optional, Sequence

from .checkpoint import atomic_write_json, atomic_write_text

__all__ = ["RunInfo", "evaluate_cached", "evaluate_sweep", "find_runs", "format_table", "read_metrics",
           "summary_rows", "write_summary"]

DONE, ERROR, LOCK, META = "done.json", "error.txt", "lock", "sweep_run.json"
EVAL_RE = re.compile(r"^sweep-eval-n(\d+)-(circle|random)-(\d+)ep\.json$")


def _read_json(path: str) -> Optional[dict]:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


@dataclass
class RunInfo:
    """A run directory of a sweep: ``status`` is done, failed, running, partial (has a checkpoint) or pending."""

    name: str
    run_dir: str
    meta: dict
    done: Optional[dict]
    status: str
    error: Optional[str]

    @property
    def params(self) -> dict:
        return self.meta.get("params", {})

    @property
    def labels(self) -> dict:
        return self.meta.get("labels", {})


def find_runs(sweep_dir: str, all_runs: bool = False) -> list[RunInfo]:
    """The runs of the sweep in ``sweep_dir`` (sorted by name).

    Only those of its latest invocation (``sweep.json``'s list) unless ``all_runs``: directories of
    an older version of the spec or of ppo's defaults (another config hash) are left out.
    """
    from .sweep import lock_holder_alive

    if not os.path.isdir(sweep_dir):
        raise FileNotFoundError(f"{sweep_dir}: no such sweep directory")
    listed = (_read_json(os.path.join(sweep_dir, "sweep.json")) or {}).get("runs")
    runs = []
    for name in sorted(os.listdir(sweep_dir)):
        if listed is not None and not all_runs and name not in listed:
            continue
        run_dir = os.path.join(sweep_dir, name)
        meta = _read_json(os.path.join(run_dir, META))
        if meta is None:
            continue
        done = _read_json(os.path.join(run_dir, DONE))
        error = None
        if done is not None:
            status = "done"
        elif lock_holder_alive(os.path.join(run_dir, LOCK)):
            status = "running"
        elif os.path.exists(os.path.join(run_dir, ERROR)):
            status = "failed"
        elif os.path.exists(os.path.join(run_dir, "checkpoint.pt")):
            status = "partial"
        else:
            status = "pending"
        if status != "done" and os.path.exists(os.path.join(run_dir, ERROR)):
            with open(os.path.join(run_dir, ERROR)) as f:
                lines = [line for line in f.read().strip().splitlines() if line.strip()]
            error = lines[-1] if lines else "failed"
        runs.append(RunInfo(name, run_dir, meta, done, status, error))
    return runs


def read_metrics(path: str) -> list[dict[str, Any]]:
    """Rows of a ``metrics.csv`` with numbers as floats (empty cells left out)."""
    if not os.path.exists(path):
        return []
    rows = []
    with open(path, newline="") as f:
        for raw in csv.DictReader(f):
            row: dict[str, Any] = {}
            for k, v in raw.items():
                if k is None or v is None or v == "":
                    continue
                try:
                    row[k] = float(v)
                except ValueError:
                    row[k] = v
            rows.append(row)
    return rows


# ----------------------------------------------------------------------------- evaluations


def eval_path(run_dir: str, num_agents: int, start: str, episodes: int) -> str:
    return os.path.join(run_dir, f"sweep-eval-n{num_agents}-{start}-{episodes}ep.json")


def evaluate_cached(trainer: Any, run_dir: str, num_agents: int, episodes: Optional[int] = None,
                    start: Optional[str] = None) -> dict:
    """``trainer.evaluate`` on ``num_agents`` agents, cached in the run directory by checkpoint iteration."""
    e = trainer.config.eval
    episodes, start = episodes or e.episodes, start or e.start
    path = eval_path(run_dir, num_agents, start, episodes)
    cached = _read_json(path)
    if cached is not None and cached.get("checkpoint_iteration") == trainer.iteration:
        return cached
    result = trainer.evaluate(num_agents=num_agents, episodes=episodes, start=start)
    result = {k: v for k, v in result.items() if isinstance(v, (bool, int, float, str))}
    result["checkpoint_iteration"] = trainer.iteration
    atomic_write_json(path, result)
    return result


def evaluate_sweep(sweep_dir: str, agents: Sequence[int], episodes: Optional[int] = None,
                   start: Optional[str] = None, progress: bool = True) -> dict[str, int]:
    """Evaluate every finished run on each agent count (cached); returns counts computed/cached/unfinished."""
    from .train import load_run

    counts = {"computed": 0, "cached": 0, "unfinished": 0}
    runs = find_runs(sweep_dir)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(runs), desc="evaluate", unit="run", dynamic_ncols=True)
    try:
        for run in runs:
            if run.done is None:
                counts["unfinished"] += 1
            else:
                trainer = None
                for m in agents:
                    cached = _cached_result(run, m, episodes, start)
                    if cached is not None:
                        counts["cached"] += 1
                        continue
                    if trainer is None:
                        trainer = load_run(run.run_dir)
                        trainer.log = lambda text: None
                    evaluate_cached(trainer, run.run_dir, m, episodes, start)
                    counts["computed"] += 1
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return counts


def _run_eval_defaults(run: RunInfo) -> tuple[int, str]:
    """The run's eval.episodes and eval.start (from its config.toml)."""
    import tomllib

    try:
        with open(os.path.join(run.run_dir, "config.toml"), "rb") as f:
            ev = tomllib.load(f).get("eval", {})
    except (OSError, ValueError):
        ev = {}
    return int(ev.get("episodes", 4)), str(ev.get("start", "circle"))


def _cached_result(run: RunInfo, num_agents: int, episodes: Optional[int], start: Optional[str]) -> Optional[dict]:
    default_episodes, default_start = _run_eval_defaults(run)
    path = eval_path(run.run_dir, num_agents, start or default_start, episodes or default_episodes)
    cached = _read_json(path)
    if cached is None or run.done is None or cached.get("checkpoint_iteration") != run.done.get("iteration"):
        return None
    return cached


# ----------------------------------------------------------------------------- the table


def _cell(v: Any) -> Any:
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return v


def summary_rows(sweep_dir: str, agents: Optional[Sequence[int]] = None, episodes: Optional[int] = None,
                 start: Optional[str] = None) -> tuple[list[dict], list[str]]:
    """The summary rows and their column order (see the module docstring)."""
    runs = find_runs(sweep_dir)
    meta = _read_json(os.path.join(sweep_dir, "sweep.json")) or {}
    grid_keys = list(meta.get("grid", {}))
    for run in runs:
        grid_keys += [k for k in run.params if k != "seed" and k not in grid_keys]
    rows: list[dict] = []
    metric_keys: list[str] = []
    eval_keys: list[str] = []
    for run in runs:
        row: dict[str, Any] = {"run": run.name, "run_dir": run.run_dir, "status": run.status,
                               "hash": run.meta.get("hash", ""), "seed": run.params.get("seed")}
        for k in grid_keys:
            row[k] = _cell(run.params.get(k))
        if run.done is not None:
            final = dict(run.done.get("final", {}))
            row["iteration"] = run.done.get("iteration")
            row["wall_s"] = run.done.get("wall_s")
        else:
            rows_ = read_metrics(os.path.join(run.run_dir, "metrics.csv"))
            final = rows_[-1] if rows_ else {}
            row["iteration"] = int(final["iteration"]) if "iteration" in final else None
            row["wall_s"] = None
        row["error"] = run.error or ""
        for k, v in final.items():
            if k in ("iteration",):
                continue
            col = f"final_{k}" if not k.startswith("eval_") else k
            row[col] = _cell(v)
            if col not in metric_keys:
                metric_keys.append(col)
        # cached evaluations: the requested setting, else every cached file (most episodes wins)
        default_episodes, default_start = _run_eval_defaults(run)
        found: dict[tuple[int, str], tuple[int, dict]] = {}
        for path in glob.glob(os.path.join(run.run_dir, "sweep-eval-n*-*-*ep.json")):
            m = EVAL_RE.match(os.path.basename(path))
            if m is None:
                continue
            n, st, ep = int(m.group(1)), m.group(2), int(m.group(3))
            if agents is not None and n not in agents:
                continue
            if start is not None and st != start:
                continue
            if episodes is not None and ep != episodes:
                continue
            result = _read_json(path)
            if result is None or (run.done is not None and result.get("checkpoint_iteration") != run.done.get("iteration")):
                continue
            if (n, st) not in found or ep > found[(n, st)][0]:
                found[(n, st)] = (ep, result)
        for (n, st), (ep, result) in sorted(found.items()):
            prefix = f"eval_n{n}_" if st == default_start else f"eval_n{n}_{st}_"
            for k, v in result.items():
                if k in ("num_agents", "start", "deterministic") or isinstance(v, (str, bool)):
                    continue
                col = prefix + k
                row[col] = v
                if col not in eval_keys:
                    eval_keys.append(col)
        rows.append(row)
    columns = ["run", "status", "seed", *grid_keys, "iteration", "wall_s", *sorted(metric_keys), *eval_keys,
               "hash", "run_dir", "error"]
    return rows, columns


def write_summary(sweep_dir: str, out: Optional[str] = None, agents: Optional[Sequence[int]] = None,
                  episodes: Optional[int] = None, start: Optional[str] = None) -> str:
    """Write the summary CSV (default ``SWEEP/summary.csv``) atomically; returns its path."""
    rows, columns = summary_rows(sweep_dir, agents, episodes, start)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow(row)
    path = out or os.path.join(sweep_dir, "summary.csv")
    atomic_write_text(path, buffer.getvalue())
    return path


def _fmt(v: Any) -> str:
    if v is None or v == "":
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_table(sweep_dir: str, results: Sequence[dict]) -> str:
    """The end-of-sweep table: one line per run with its status, iterations and final evaluation."""
    info = {r.name: r for r in find_runs(sweep_dir)}
    lines = []
    header = ["run", "status", "iter", "eval_mean_return", "eval_final_reward", "note"]
    table = []
    for r in results:
        run = info.get(r["name"])
        final = (run.done or {}).get("final", {}) if run is not None else {}
        status = r["status"]
        if status == "done":
            status = "done (skipped)" if r.get("skipped") else "done"
            if r.get("resumed_from"):
                status = f"done (resumed at {r['resumed_from']})"
        note = r.get("error", "") if r["status"] == "failed" else ""
        if r["status"] == "busy":
            holder = r.get("holder") or {}
            note = f"running elsewhere (pid {holder.get('pid')} on {holder.get('host')})"
        if r["status"] == "failed":
            note += f"  [traceback: {os.path.join(r.get('run_dir') or (run.run_dir if run else ''), ERROR)}]"
        table.append([r["name"], status, _fmt((run.done or {}).get("iteration") if run else None),
                      _fmt(final.get("eval_mean_return")), _fmt(final.get("eval_final_reward")), note])
    widths = [max(len(str(x)) for x in col) for col in zip(header, *table)] if table else [len(h) for h in header]
    widths[-1] = 0
    for row in [header, ["-" * w for w in widths[:-1]] + [""], *table]:
        lines.append("  ".join(str(x).ljust(w) for x, w in zip(row, widths)).rstrip())
    counts = {}
    for r in results:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    lines.append(", ".join(f"{v} {k}" for k, v in sorted(counts.items())) or "no runs")
    return "\n".join(lines)
