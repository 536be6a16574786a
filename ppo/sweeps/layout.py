"""Where a sweep keeps what: the files of a sweep directory and of its run directories, their readers and writers.

::

    SWEEP/
      spec.toml           a copy of the spec of the latest invocation
      sweep.json          name, spec path, grid keys -> labels, seeds, [evaluate], runs (latest invocation)
      summary.csv         one row per run (ppo.sweeps.summary)
      submitit/           the SLURM backend's job folders and jobs.json
      <name>-<hash>/      one run directory per run (ppo.sweeps.spec names it)
        sweep_run.json    name, hash, grid values (params) and their labels
        config.toml, checkpoint.pt, metrics.csv, tensorboard/   ppo.train's files
        train.log         the run's output (appended by every attempt)
        lock              held while a process trains the run (ppo.locks)
        error.txt         the traceback of the last failed attempt (removed once done)
        done.json         written last, atomically, with the final metrics: the run is complete
        sweep-eval-n<M>-<K>ep.json   cached evaluations (ppo.sweeps.evaluations)

Everything here only reads and writes files; nothing trains.
"""

from __future__ import annotations

import contextlib
import csv
import os
import re
import tomllib
from dataclasses import dataclass
from typing import Any, Optional

from ..checkpoint import atomic_write_json, atomic_write_text, read_json
from ..locks import lock_holder_alive
from ..train import CHECKPOINT, CONFIG, METRICS

__all__ = [
    "CHECKPOINT",
    "CONFIG",
    "DONE",
    "ERROR",
    "LOCK",
    "LOG",
    "METRICS",
    "RUN_META",
    "SPEC_COPY",
    "SUBMITIT",
    "SUMMARY",
    "SWEEP_META",
    "RunInfo",
    "eval_path",
    "find_runs",
    "is_done",
    "last_error_line",
    "parse_eval_name",
    "read_metrics",
    "read_run_config",
    "read_sweep_meta",
    "write_run_meta",
    "write_sweep_meta",
    "write_done",
    "write_error",
]

# the sweep directory
SPEC_COPY = "spec.toml"
SWEEP_META = "sweep.json"
SUMMARY = "summary.csv"
SUBMITIT = "submitit"
# a run directory (besides ppo.train's CHECKPOINT, CONFIG and METRICS)
RUN_META = "sweep_run.json"
LOG = "train.log"
LOCK = "lock"
ERROR = "error.txt"
DONE = "done.json"

_EVAL_RE = re.compile(r"^sweep-eval-n(\d+)-(\d+)ep\.json$")


def eval_path(run_dir: str, num_agents: int, episodes: int) -> str:
    """The cached evaluation of a run on ``num_agents`` agents with ``episodes`` random starts."""
    return os.path.join(run_dir, f"sweep-eval-n{num_agents}-{episodes}ep.json")


def parse_eval_name(filename: str) -> Optional[tuple[int, int]]:
    """``(num_agents, episodes)`` of an :func:`eval_path` file name, else None."""
    m = _EVAL_RE.match(filename)
    return (int(m.group(1)), int(m.group(2))) if m else None


def write_sweep_meta(sweep_dir: str, spec_text: str, meta: dict) -> None:
    """``spec.toml`` and ``sweep.json`` of the latest invocation."""
    atomic_write_text(os.path.join(sweep_dir, SPEC_COPY), spec_text)
    atomic_write_json(os.path.join(sweep_dir, SWEEP_META), meta)


def read_sweep_meta(sweep_dir: str) -> dict:
    meta = read_json(os.path.join(sweep_dir, SWEEP_META))
    return meta if isinstance(meta, dict) else {}


def write_run_meta(run_dir: str, meta: dict) -> None:
    """``sweep_run.json`` (name, hash, params, labels), written once: it marks a directory as a run of a sweep."""
    path = os.path.join(run_dir, RUN_META)
    if not os.path.exists(path):
        atomic_write_json(path, meta)


def is_done(run_dir: str) -> bool:
    return os.path.exists(os.path.join(run_dir, DONE))


def write_done(run_dir: str, done: dict) -> None:
    """Mark the run complete (atomically; the last file a run writes) and drop an earlier ``error.txt``."""
    atomic_write_json(os.path.join(run_dir, DONE), done)
    with contextlib.suppress(FileNotFoundError):
        os.remove(os.path.join(run_dir, ERROR))


def write_error(run_dir: str, text: str) -> None:
    atomic_write_text(os.path.join(run_dir, ERROR), text if text.endswith("\n") else text + "\n")


def last_error_line(run_dir: str) -> Optional[str]:
    """The last non-empty line of ``error.txt`` (the exception of a traceback); None without one."""
    try:
        with open(os.path.join(run_dir, ERROR), encoding="utf-8", errors="replace") as f:
            lines = [line for line in f.read().splitlines() if line.strip()]
    except FileNotFoundError:
        return None
    return lines[-1] if lines else "failed"


def read_run_config(run_dir: str) -> dict:
    """The run's ``config.toml`` as a dict (empty when missing or unreadable)."""
    try:
        with open(os.path.join(run_dir, CONFIG), "rb") as f:
            return tomllib.load(f)
    except (OSError, ValueError):
        return {}


def read_metrics(path: str) -> list[dict[str, Any]]:
    """Rows of a ``metrics.csv`` with numbers as floats (empty cells left out; no file: no rows)."""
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


@dataclass
class RunInfo:
    """A run directory of a sweep: ``status`` is done, running (a live process holds its lock), failed,
    partial (has a checkpoint) or pending; ``done`` is its ``done.json``."""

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
    """The runs of the sweep in ``sweep_dir`` (directories holding ``sweep_run.json``), sorted by name.

    Only those of its latest invocation (``sweep.json``'s list) unless ``all_runs``: directories of
    an older version of the spec or of ppo's defaults (another config hash) are left out.
    """
    if not os.path.isdir(sweep_dir):
        raise FileNotFoundError(f"{sweep_dir}: no such sweep directory")
    listed = read_sweep_meta(sweep_dir).get("runs")
    runs = []
    for name in sorted(os.listdir(sweep_dir)):
        if listed is not None and not all_runs and name not in listed:
            continue
        run_dir = os.path.join(sweep_dir, name)
        meta = read_json(os.path.join(run_dir, RUN_META))
        if not isinstance(meta, dict):
            continue
        done = read_json(os.path.join(run_dir, DONE))
        if not isinstance(done, dict):
            done = None
        status = "done" if done is not None else _unfinished_status(run_dir)
        error = None if done is not None else last_error_line(run_dir)
        runs.append(RunInfo(name, run_dir, meta, done, status, error))
    return runs


def _unfinished_status(run_dir: str) -> str:
    if lock_holder_alive(os.path.join(run_dir, LOCK)):
        return "running"
    if os.path.exists(os.path.join(run_dir, ERROR)):
        return "failed"
    if os.path.exists(os.path.join(run_dir, CHECKPOINT)):
        return "partial"
    return "pending"
