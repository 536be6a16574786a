"""Running one run of a sweep: lock it, train it to completion (resuming), evaluate it, mark it done.

:func:`run_one` is what every backend calls, in whatever process it runs the run. It never raises
for a failing run: the traceback goes to ``RUN/error.txt`` and the run is retried by the next
invocation of the sweep. Its result is a dict with ``name`` and ``status``:

- ``done``: ``skipped`` (it was already done before this call) and ``resumed_from`` (the iteration
  this call resumed at; 0 when it started fresh);
- ``failed``: ``error``, the exception's one-line summary;
- ``busy``: another live process holds the run's lock (``holder``, its lock JSON).
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import sys
import time
import traceback
from typing import Any, Iterator, Optional, TextIO

import torch

from ..config import Config, save_config
from ..locks import LockHeldError, holding_lock, slurm_owner
from ..train import Trainer
from .evaluations import evaluate_cached
from .layout import CONFIG, LOCK, LOG, is_done, write_done, write_error, write_run_meta

__all__ = ["run_one"]


def run_one(job: dict, owner: Optional[str] = None) -> dict:
    """Train one run of a sweep to completion (resuming) and write its ``done.json`` (see the module docstring).

    ``job`` is :meth:`ppo.sweeps.spec.RunPlan.job`; ``owner`` identifies a lock of an earlier
    incarnation of this process's job (default: the SLURM job id, :func:`ppo.locks.slurm_owner`).
    """
    run_dir, name = job["run_dir"], job["name"]
    if is_done(run_dir):
        return {"name": name, "status": "done", "skipped": True}
    os.makedirs(run_dir, exist_ok=True)
    try:
        with holding_lock(os.path.join(run_dir, LOCK), owner=owner or slurm_owner()):
            if is_done(run_dir):  # finished by another process between our check and the lock
                return {"name": name, "status": "done", "skipped": True}
            return _train_locked(job)
    except LockHeldError as e:
        return {"name": name, "status": "busy", "holder": e.holder}


@contextlib.contextmanager
def _output_to(path: str) -> Iterator[TextIO]:
    """Send this run's prints and warnings (``sys.stdout``/``sys.stderr``) to its log file."""
    with open(path, "a", buffering=1) as log:
        old = sys.stdout, sys.stderr
        sys.stdout = sys.stderr = log
        try:
            yield log
        finally:
            sys.stdout, sys.stderr = old


def _train_locked(job: dict) -> dict:
    run_dir, name = job["run_dir"], job["name"]
    t0 = time.time()
    try:
        config = Config.from_dict(job["config"])
        write_run_meta(run_dir, {"name": name, "hash": job["hash"], "params": job["params"], "labels": job["labels"]})
        save_config(config, os.path.join(run_dir, CONFIG))
        if not config.train.num_threads:
            torch.set_num_threads(max(1, int(job.get("threads") or 1)))
        with _output_to(os.path.join(run_dir, LOG)) as log:
            print(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} pid {os.getpid()} on {socket.gethostname()}", file=log)
            trainer = Trainer(config, run_dir, log=lambda text: print(text, file=log))
            resumed_from = trainer.iteration if trainer.try_resume() else 0
            row = trainer.run()
            evaluations = {}
            ev = job.get("evaluate")
            if ev:
                for m in ev["agents"]:
                    result = evaluate_cached(trainer, run_dir, m, ev.get("episodes"))
                    evaluations[f"n{m}"] = {k: v for k, v in result.items() if isinstance(v, (int, float))}
        write_done(
            run_dir,
            {
                "name": name,
                "hash": job["hash"],
                "status": "done",
                "iteration": trainer.iteration,
                "resumed_from": resumed_from,
                "final": _json_metrics(row),
                "evaluations": evaluations,
                "wall_s": round(time.time() - t0, 3),
                "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "host": socket.gethostname(),
                "pid": os.getpid(),
            },
        )
        return {"name": name, "status": "done", "skipped": False, "resumed_from": resumed_from}
    except Exception as e:  # a failed run is reported and retried on the next invocation
        write_error(run_dir, traceback.format_exc())
        return {"name": name, "status": "failed", "error": f"{type(e).__name__}: {e}"}


def _json_metrics(row: dict) -> dict:
    """The plain values of a metrics row, non-finite floats as null (JSON has no NaN)."""
    out: dict[str, Any] = {}
    for k, v in row.items():
        if isinstance(v, float) and not math.isfinite(v):
            out[k] = None
        elif isinstance(v, (bool, int, float, str)) or v is None:
            out[k] = v
    return out
