"""Sweep figures in the style of the thesis' chapter 6 (figures 6.1-6.8).

- :func:`plot_sweep`: one panel per ``group_by`` key; in each, the learning curve of every group
  (runs sharing that key's value, over seeds and the other grid values) as the interquartile mean
  over its runs at each x with a shaded 95 % percentile bootstrap interval over the runs
  (:func:`ppo.statistics.aggregate_runs`, Agarwal et al. 2021); or, with ``panel_by``, one panel per
  value of that key, each with the curves of one ``group_by`` key;
- :func:`plot_episodes`: one evaluation episode of each chosen run, side by side (thesis figure 6.7),
  drawn with :meth:`ppo.Trainer.render_episode` (``swarm.render_episode``).
"""

from __future__ import annotations

import math
import os
import tempfile
import tomllib
from typing import Any, Optional, Sequence

import numpy as np

from ..plots import pyplot, save_figure
from ..statistics import aggregate_runs
from ..train import load_run
from .layout import METRICS, RunInfo, find_runs, read_metrics
from .spec import SpecError

__all__ = ["aggregate_curves", "parse_filters", "plot_episodes", "plot_sweep", "select_runs"]

#: A learning curve: x values and y values, shapes [T] and [T].
Curve = tuple[np.ndarray, np.ndarray]


def parse_filters(items: Sequence[str]) -> dict[str, list]:
    """``["policy.num_hops=2", "latent=8"]`` -> ``{key: [values]}`` (values parsed as TOML, else strings)."""
    out: dict[str, list] = {}
    for item in items:
        if "=" not in item:
            raise SpecError(f"--filter {item!r}: expected KEY=VALUE, e.g. policy.latent_size=8")
        key, text = (s.strip() for s in item.split("=", 1))
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        out.setdefault(key, []).append(value)
    return out


def _resolve_key(key: str, runs: Sequence[RunInfo]) -> str:
    """A full grid key from a full key, a label or ``seed``."""
    keys: dict[str, str] = {"seed": "seed"}
    for run in runs:
        for k in run.params:
            keys.setdefault(k, k)
        for k, label in run.labels.items():
            keys.setdefault(label, k)
    if key not in keys:
        raise SpecError(
            f"{key}: not a grid key of this sweep (keys: {sorted(set(keys.values()))}; "
            f"labels: {sorted(k for k in keys if k not in keys.values())})"
        )
    return keys[key]


def _equal(a: Any, b: Any) -> bool:
    def number(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    if number(a) and number(b):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    return a == b or str(a) == str(b)


def select_runs(runs: Sequence[RunInfo], filters: dict[str, list], include_partial: bool = False) -> list[RunInfo]:
    """Runs whose grid values pass every filter (values of one key: any of them)."""
    resolved = {_resolve_key(k, runs): v for k, v in filters.items()}
    out = []
    for run in runs:
        if run.status != "done" and not (include_partial and run.status in ("partial", "running", "failed")):
            continue
        if all(any(_equal(run.params.get(k), v) for v in values) for k, values in resolved.items()):
            out.append(run)
    return out


def aggregate_curves(
    curves: Sequence[Curve], confidence: float = 0.95
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Interquartile mean and its bootstrap interval over curves ``(x, y)`` at each x: x values shared
    by the runs are aligned exactly; otherwise every curve is interpolated onto 100 points of the
    common x range. Returns x, iqm, low, high, n (shapes [X]; one run at an x: low = high = its value).
    """
    curves = [(x, y) for x, y in curves if len(x)]
    if not curves:
        return np.array([]), np.array([]), np.array([]), np.array([]), np.array([])
    xs = np.unique(np.concatenate([x for x, _ in curves]))
    shared = sum(len(x) for x, _ in curves) / (len(curves) * len(xs))
    if shared < 0.5 and len(curves) > 1:  # different x grids (e.g. wall time): interpolate
        lo, hi = max(x.min() for x, _ in curves), min(x.max() for x, _ in curves)
        if hi <= lo:
            lo, hi = min(x.min() for x, _ in curves), max(x.max() for x, _ in curves)
        xs = np.linspace(lo, hi, 100)
        table = np.full((len(curves), len(xs)), np.nan)
        for i, (x, y) in enumerate(curves):
            order = np.argsort(x)
            inside = (xs >= x.min()) & (xs <= x.max())
            table[i, inside] = np.interp(xs[inside], x[order], y[order])
    else:
        table = np.full((len(curves), len(xs)), np.nan)
        for i, (x, y) in enumerate(curves):
            table[i, np.searchsorted(xs, x)] = y
    n = np.sum(~np.isnan(table), axis=0)
    keep = n > 0
    xs, table, n = xs[keep], table[:, keep], n[keep]
    stats = [aggregate_runs(column[~np.isnan(column)], confidence=confidence, reps=1000) for column in table.T]
    iqm, low, high = (np.array([s[k] for s in stats]) for k in ("iqm", "iqm_low", "iqm_high"))
    return xs, iqm, low, high, n


def _curve(run: RunInfo, x: str, y: str, columns: set) -> Curve:
    rows = read_metrics(os.path.join(run.run_dir, METRICS))
    for r in rows:
        columns.update(r)
    pts = [
        (r[x], r[y])
        for r in rows
        if isinstance(r.get(x), float) and isinstance(r.get(y), float) and math.isfinite(r[x]) and math.isfinite(r[y])
    ]
    if not pts:
        return np.array([]), np.array([])
    arr = np.array(pts, dtype=float)
    # a resumed run can repeat x values (never after ppo's truncation, but be safe): keep the last
    _, last = np.unique(arr[::-1, 0], return_index=True)
    arr = arr[::-1][last]
    return arr[:, 0], arr[:, 1]


def _sort_key(v: Any) -> tuple:
    return (0, float(v), "") if isinstance(v, (int, float)) and not isinstance(v, bool) else (1, 0.0, str(v))


def plot_sweep(
    sweep_dir: str,
    y: str,
    x: str = "iteration",
    group_by: Sequence[str] = (),
    filters: Optional[dict[str, list]] = None,
    out: Optional[str] = None,
    include_partial: bool = False,
    title: Optional[str] = None,
    panel_by: Optional[str] = None,
) -> str:
    """Learning curves (IQM over runs, bootstrap-interval bands) per group, one panel per ``group_by`` key.

    With ``panel_by`` (a grid key), one panel per value of that key instead, each with the curves of
    the single ``group_by`` key over that panel's runs (e.g. hops per reward function), each panel
    with its own y range.
    """
    runs = find_runs(sweep_dir)
    if not runs:
        raise SpecError(f"{sweep_dir}: no runs (run the sweep first)")
    if not group_by:
        raise SpecError("--group-by: give at least one grid key")
    if panel_by is not None and len(group_by) != 1:
        raise SpecError(f"--panel-by {panel_by}: give exactly one --group-by key (got {list(group_by)})")
    keys = [_resolve_key(k, runs) for k in group_by]
    chosen = select_runs(runs, filters or {}, include_partial)
    if not chosen:
        which = "" if include_partial else "finished "
        raise SpecError(f"{sweep_dir}: no {which}runs match the filters {filters or {}}")
    columns: set = set()
    curves = {run.name: _curve(run, x, y, columns) for run in chosen}
    if y not in columns or x not in columns:
        missing = y if y not in columns else x
        raise SpecError(f"{missing}: not a column of metrics.csv (columns: {sorted(columns)})")
    # panels: (title, grid key of the curves, its shown name, the panel's runs)
    if panel_by is None:
        panels = [(f"by {shown}", key, shown, chosen) for key, shown in zip(keys, group_by)]
    else:
        panel_key = _resolve_key(panel_by, runs)
        values: dict[str, tuple[Any, list]] = {}
        for run in chosen:
            value = run.params.get(panel_key)
            values.setdefault(str(value), (value, []))[1].append(run)
        panels = [
            (f"{panel_by} = {value}", keys[0], group_by[0], members)
            for value, members in sorted(values.values(), key=lambda vm: _sort_key(vm[0]))
        ]
    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 3.8), squeeze=False, sharey=panel_by is None)
    for ax, (panel_title, key, shown, members_of_panel) in zip(axes[0], panels):
        _draw_groups(ax, members_of_panel, curves, key, shown)
        if x in ("iteration", "global_step", "agent_steps"):
            from matplotlib.ticker import MaxNLocator

            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel(x.replace("_", " "))
        ax.set_title(panel_title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel(y.replace("_", " "))
    if filters:
        fig.suptitle(title or ", ".join(f"{k} = {'|'.join(map(str, v))}" for k, v in filters.items()), fontsize=10)
    elif title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    if out is None:
        suffix = "".join(f"_{k}={'+'.join(map(str, v))}" for k, v in (filters or {}).items())
        panels_name = f"-per-{panel_by}" if panel_by else ""
        out = os.path.join(sweep_dir, f"plot-{y}-by-{'-'.join(group_by)}{panels_name}{suffix}.png".replace("/", "_"))
    save_figure(fig, out)
    plt.close(fig)
    return out


def _draw_groups(ax: Any, runs: Sequence[RunInfo], curves: dict, key: str, shown: str) -> None:
    """One IQM curve with its bootstrap-interval band per value of ``key`` among ``runs``."""
    groups: dict[str, tuple[Any, list]] = {}
    for run in runs:
        value = run.params.get(key)
        groups.setdefault(str(value), (value, []))[1].append(curves[run.name])
    for i, (_, (value, members)) in enumerate(sorted(groups.items(), key=lambda kv: _sort_key(kv[1][0]))):
        xs, iqm, low, high, n = aggregate_curves(members)
        if not len(xs):
            continue
        color = f"C{i % 10}"
        ax.plot(xs, iqm, color=color, lw=1.6, label=f"{shown} = {value} (n={len(members)})")
        ax.fill_between(xs, low, high, color=color, alpha=0.25, lw=0)


def _find_run(runs: Sequence[RunInfo], sweep_dir: str, name: str) -> RunInfo:
    path = os.path.abspath(name)
    for run in runs:
        if os.path.abspath(run.run_dir) == path or run.name == name:
            return run
    matches = [r for r in runs if r.name.startswith(name) or r.meta.get("hash") == name]
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise SpecError(f"{name}: no run of {sweep_dir} has this name, prefix or hash")
    raise SpecError(f"{name}: ambiguous, matches {[r.name for r in matches][:5]}")


def plot_episodes(
    sweep_dir: str,
    names: Sequence[str],
    out: Optional[str] = None,
    num_agents: Optional[int] = None,
    start: str = "circle",
) -> str:
    """One evaluation episode of each named run (name, prefix, hash or path), side by side in one PNG."""
    runs = find_runs(sweep_dir)
    chosen = [_find_run(runs, sweep_dir, n) for n in names]
    plt = pyplot()
    images = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, run in enumerate(chosen):
            trainer = load_run(run.run_dir)
            trainer.log = lambda text: None
            path = os.path.join(tmp, f"{i}.png")
            n = num_agents or trainer.config.env.num_agents
            trainer.render_episode(
                path,
                num_agents=num_agents,
                start=start,
                title=f"{run.name}\n{n} agents, {start} start",
            )
            images.append(plt.imread(path))
    fig, axes = plt.subplots(1, len(images), figsize=(4.6 * len(images), 4.8), squeeze=False)
    for ax, image in zip(axes[0], images):
        ax.imshow(image)
        ax.axis("off")
    fig.tight_layout()
    out = out or os.path.join(sweep_dir, "episodes.png")
    save_figure(fig, out)
    plt.close(fig)
    return out
