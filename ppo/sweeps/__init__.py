"""Sweeps: a grid of configs x seeds, one resumable run directory each (thesis chapter 6).

``python -m ppo sweep SPEC.toml`` (and ``summarize``, ``evaluate-sweep``, ``plot``); the spec format
is in :mod:`ppo.sweeps.spec`, the files a sweep writes in :mod:`ppo.sweeps.layout`.

Where things are (each module imports only the ones above it):

- :mod:`~ppo.sweeps.layout`: file names of a sweep and run directory, their readers and writers,
  :func:`find_runs` (every run of a sweep directory and its status);
- :mod:`~ppo.sweeps.spec`: parsing and checking a spec, expanding it into :class:`RunPlan` s;
- :mod:`~ppo.sweeps.evaluations`: cached evaluations of finished runs on other agent counts;
- :mod:`~ppo.sweeps.worker`: :func:`run_one`, one run: lock (:mod:`ppo.locks`), train, evaluate, ``done.json``;
- :mod:`~ppo.sweeps.backend`: the :class:`Backend` interface and the progress bar;
  :mod:`~ppo.sweeps.local` (a process pool) and :mod:`~ppo.sweeps.slurm` (submitit; imported only
  for ``--backend slurm``) implement it;
- :mod:`~ppo.sweeps.summary`: ``summary.csv`` (per seed), ``aggregate.csv`` (IQM + bootstrap interval over seeds)
  and the end-of-sweep table;
- :mod:`~ppo.sweeps.plots`: learning curves per group, example episodes;
- :mod:`~ppo.sweeps.runner`: :func:`run_sweep`, the whole sweep (and how sweeps cooperate);
- :mod:`~ppo.sweeps.cli`: the commands.
"""

from .backend import Backend
from .cli import main, register_commands
from .evaluations import evaluate_cached, evaluate_sweep
from .layout import DONE, ERROR, LOCK, RunInfo, find_runs, read_metrics
from .local import LocalBackend
from .plots import aggregate_curves, parse_filters, plot_episodes, plot_sweep, select_runs
from .runner import make_backend, run_sweep
from .spec import Axis, RunPlan, SpecError, SweepSpec, check_key, config_hash, expand_spec, load_spec
from .summary import aggregate_rows, format_table, summary_rows, write_summary
from .worker import run_one

__all__ = [
    "DONE",
    "ERROR",
    "LOCK",
    "Axis",
    "Backend",
    "LocalBackend",
    "RunInfo",
    "RunPlan",
    "SpecError",
    "SweepSpec",
    "aggregate_curves",
    "aggregate_rows",
    "check_key",
    "config_hash",
    "evaluate_cached",
    "evaluate_sweep",
    "expand_spec",
    "find_runs",
    "format_table",
    "load_spec",
    "main",
    "make_backend",
    "parse_filters",
    "plot_episodes",
    "plot_sweep",
    "read_metrics",
    "register_commands",
    "run_one",
    "run_sweep",
    "select_runs",
    "summary_rows",
    "write_summary",
]
