"""The results of a sweep: ``SWEEP/summary.csv`` (one row per run), ``SWEEP/aggregate.csv`` (one row
per grid point, over its seeds) and the end-of-sweep table.

:func:`write_summary` writes (atomically) the run directory, status, seed, the grid values, the
final training metrics (``done.json``, else the last row of ``metrics.csv``) and the cached
evaluations (:mod:`ppo.sweeps.evaluations`) as ``eval_n<M>_<metric>`` columns: the per-seed final
values. Next to it, :func:`aggregate_rows` groups the finished runs by their grid values (all but the
seed) and reports, for the protocol's headline columns (:data:`AGGREGATED_SUFFIXES`, e.g.
``eval_random_solved_rate``), the interquartile mean over the seeds and its percentile bootstrap
interval (:func:`ppo.statistics.aggregate_runs`; with one column per group the stratified bootstrap
of Agarwal et al. 2021 is a bootstrap over the seeds) as ``<column>_iqm``, ``_low``, ``_high``.
"""

from __future__ import annotations

import csv
import glob
import io
import json
import math
import os
from typing import Any, Optional, Sequence

from ..checkpoint import atomic_write_text, read_json
from ..config import EvalConfig
from ..locks import describe_holder
from ..statistics import aggregate_runs
from .layout import ERROR, METRICS, SUMMARY, RunInfo, find_runs, parse_eval_name, read_metrics, read_sweep_meta

__all__ = ["AGGREGATED_SUFFIXES", "aggregate_path", "aggregate_rows", "format_table", "summary_rows", "write_summary"]

#: ``eval_*`` summary columns ending in one of these are aggregated over seeds (:func:`aggregate_rows`).
#: ``_rate``: the success rates (``solved_rate``, ``capture_rate``, ...) of the circle-start trajectory and the
#: random-start set; ``final_cluster_distance``: box clustering's distance term (units of W).
AGGREGATED_SUFFIXES = ("_rate", "mean_return", "final_mean_pairwise_distance", "final_cluster_distance")


def _cell(v: Any) -> Any:
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return v


def _final_metrics(run: RunInfo) -> tuple[dict, Optional[int], Optional[float]]:
    """The run's final metrics, iteration and wall time: ``done.json``, else the last row of ``metrics.csv``."""
    if run.done is not None:
        return dict(run.done.get("final", {})), run.done.get("iteration"), run.done.get("wall_s")
    rows = read_metrics(os.path.join(run.run_dir, METRICS))
    final = rows[-1] if rows else {}
    return final, int(final["iteration"]) if "iteration" in final else None, None


def _cached_evaluations(run: RunInfo, agents: Optional[Sequence[int]], episodes: Optional[int]) -> dict[int, dict]:
    """``num_agents -> result`` of the run's cached evaluations at its final checkpoint that match the
    requested setting (None: any; of several episode counts the most episodes wins)."""
    found: dict[int, tuple[int, dict]] = {}
    for path in glob.glob(os.path.join(run.run_dir, "sweep-eval-n*-*ep.json")):
        parsed = parse_eval_name(os.path.basename(path))
        if parsed is None:
            continue
        n, ep = parsed
        if (agents is not None and n not in agents) or (episodes is not None and ep != episodes):
            continue
        result = read_json(path)
        if not isinstance(result, dict):
            continue
        if run.done is not None and result.get("checkpoint_iteration") != run.done.get("iteration"):
            continue  # computed at an earlier checkpoint
        if n not in found or ep > found[n][0]:
            found[n] = (ep, result)
    return {key: result for key, (_, result) in sorted(found.items())}


def summary_rows(
    sweep_dir: str, agents: Optional[Sequence[int]] = None, episodes: Optional[int] = None
) -> tuple[list[dict], list[str]]:
    """The summary rows and their column order (see the module docstring)."""
    runs = find_runs(sweep_dir)
    grid_keys = list(read_sweep_meta(sweep_dir).get("grid", {}))
    for run in runs:
        grid_keys += [k for k in run.params if k != "seed" and k not in grid_keys]
    rows: list[dict] = []
    metric_keys: list[str] = []
    eval_keys: list[str] = []
    for run in runs:
        row: dict[str, Any] = {
            "run": run.name,
            "run_dir": run.run_dir,
            "status": run.status,
            "hash": run.meta.get("hash", ""),
            "seed": run.params.get("seed"),
        }
        for k in grid_keys:
            row[k] = _cell(run.params.get(k))
        final, row["iteration"], row["wall_s"] = _final_metrics(run)
        row["error"] = run.error or ""
        for k, v in final.items():
            if k == "iteration":
                continue
            col = k if k.startswith("eval_") else f"final_{k}"
            row[col] = _cell(v)
            if col not in metric_keys:
                metric_keys.append(col)
        for n, result in _cached_evaluations(run, agents, episodes).items():
            prefix = f"eval_n{n}_"
            for k, v in result.items():
                if k in ("num_agents", "deterministic", "confidence") or isinstance(v, (str, bool)):
                    continue
                row[prefix + k] = v
                if prefix + k not in eval_keys:
                    eval_keys.append(prefix + k)
        rows.append(row)
    columns = [
        "run",
        "status",
        "seed",
        *grid_keys,
        "iteration",
        "wall_s",
        *sorted(metric_keys),
        *eval_keys,
        "hash",
        "run_dir",
        "error",
    ]
    return rows, columns


def _number(value: Any) -> Optional[float]:
    """A finite float of a summary cell, else None."""
    if isinstance(value, bool):
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def aggregate_rows(
    rows: Sequence[dict],
    group_keys: Sequence[str],
    confidence: float = EvalConfig().confidence,
    reps: int = 2000,
    seed: int = 0,
) -> tuple[list[dict], list[str]]:
    """One row per grid point (the values of ``group_keys``) over its finished runs (the seeds):
    ``runs``, ``seeds`` and, for every ``eval_*`` column ending in one of :data:`AGGREGATED_SUFFIXES`,
    ``<column>_iqm``, ``<column>_low``, ``<column>_high`` (:func:`ppo.statistics.aggregate_runs`, seeded:
    the same rows give the same numbers). Runs without a finite value of a column are left out of it."""
    done = [r for r in rows if r.get("status") == "done"]
    metrics = sorted({k for r in done for k in r if k.startswith("eval_") and k.endswith(AGGREGATED_SUFFIXES)})
    groups: dict[tuple, list[dict]] = {}
    for r in done:
        groups.setdefault(tuple(str(r.get(k)) for k in group_keys), []).append(r)
    out = []
    for members in groups.values():
        row: dict[str, Any] = {k: members[0].get(k) for k in group_keys}
        row["runs"] = len(members)
        row["seeds"] = " ".join(str(r.get("seed")) for r in members)
        for m in metrics:
            values = [x for x in (_number(r.get(m)) for r in members) if x is not None]
            if values:
                agg = aggregate_runs(values, confidence=confidence, reps=reps, seed=seed)
                row[f"{m}_iqm"], row[f"{m}_low"], row[f"{m}_high"] = agg["iqm"], agg["iqm_low"], agg["iqm_high"]
        out.append(row)
    columns = [*group_keys, "runs", "seeds", *(f"{m}_{s}" for m in metrics for s in ("iqm", "low", "high"))]
    return out, columns


def aggregate_path(summary_path: str) -> str:
    """``aggregate.csv`` beside a ``summary.csv``; ``F-aggregate.csv`` beside another ``F.csv``."""
    head, name = os.path.split(summary_path)
    stem = name[: -len(".csv")] if name.endswith(".csv") else name
    return os.path.join(head, "aggregate.csv" if name == SUMMARY else f"{stem}-aggregate.csv")


def _write_csv(path: str, rows: Sequence[dict], columns: Sequence[str]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(columns), extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow(row)
    atomic_write_text(path, buffer.getvalue())


def write_summary(
    sweep_dir: str,
    out: Optional[str] = None,
    agents: Optional[Sequence[int]] = None,
    episodes: Optional[int] = None,
) -> str:
    """Write the summary CSV (default ``SWEEP/summary.csv``, one row per run) and, beside it, the
    aggregate over seeds (:func:`aggregate_path`, :func:`aggregate_rows`), atomically; returns the
    summary's path."""
    rows, columns = summary_rows(sweep_dir, agents, episodes)
    path = out or os.path.join(sweep_dir, SUMMARY)
    _write_csv(path, rows, columns)
    group_keys = columns[columns.index("seed") + 1 : columns.index("iteration")]
    _write_csv(aggregate_path(path), *aggregate_rows(rows, group_keys))
    return path


def _fmt(v: Any) -> str:
    if v is None or v == "":
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _status_and_note(result: dict, run: Optional[RunInfo]) -> tuple[str, str]:
    """How the table shows one run's result of this invocation."""
    status = result["status"]
    if status == "done":
        done = (run.done or {}) if run is not None else {}
        if result.get("elsewhere"):
            return "done (elsewhere)", f"finished by pid {done.get('pid')} on host {done.get('host')}"
        if result.get("resumed_from"):
            return f"done (resumed at {result['resumed_from']})", ""
        return ("done (skipped)" if result.get("skipped") else "done"), ""
    if status == "busy":
        return status, f"running elsewhere ({describe_holder(result.get('holder'))})"
    if status == "failed":
        where = os.path.join(run.run_dir, ERROR) if run is not None else ERROR
        return status, f"{result.get('error', '')}  [traceback: {where}]"
    return status, ""


def format_table(sweep_dir: str, results: Sequence[dict]) -> str:
    """The end-of-sweep table: one line per run with its status, iterations and final evaluation."""
    info = {r.name: r for r in find_runs(sweep_dir)}
    header = ["run", "status", "iter", "eval_mean_return", "eval_final_reward", "note"]
    table = []
    for r in results:
        run = info.get(r["name"])
        done = (run.done or {}) if run is not None else {}
        final = done.get("final", {})
        status, note = _status_and_note(r, run)
        table.append(
            [
                r["name"],
                status,
                _fmt(done.get("iteration")),
                _fmt(final.get("eval_mean_return")),
                _fmt(final.get("eval_final_reward")),
                note,
            ]
        )
    widths = [max(len(str(x)) for x in col) for col in zip(header, *table)] if table else [len(h) for h in header]
    widths[-1] = 0
    lines = [
        "  ".join(str(x).ljust(w) for x, w in zip(row, widths)).rstrip()
        for row in [header, ["-" * w for w in widths[:-1]] + [""], *table]
    ]
    counts: dict[str, int] = {}
    for r in results:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    lines.append(", ".join(f"{v} {k}" for k, v in sorted(counts.items())) or "no runs")
    return "\n".join(lines)
