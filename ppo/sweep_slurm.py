"""The SLURM backend of :mod:`ppo.sweep`: one submitit job array, requeued at the time limit.

Needs ``submitit`` (``pip install submitit``, the ``slurm`` extra); :mod:`ppo.sweep` imports this
module only for ``--backend slurm``. Each array task runs :func:`ppo.sweep.run_one` on one run.
:class:`SweepJob` is a ``submitit.helpers.Checkpointable``: when SLURM signals the time limit (or a
preemption), :meth:`SweepJob.checkpoint` releases the run's lock and returns a ``DelayedSubmission``
of itself with the same run, so the job is requeued and training resumes from the run's own last
checkpoint (nothing else needs saving). ``cluster="local"`` runs the same jobs as local processes
(tests); ``cluster=None`` lets submitit pick SLURM when it is available.
"""

from __future__ import annotations

import os
import time
from typing import Any, Optional

import submitit
from submitit.helpers import Checkpointable, DelayedSubmission

from .checkpoint import atomic_write_json, atomic_write_text
from .sweep import DONE, ERROR, LOCK, _count_running, release_lock, run_one

__all__ = ["SweepJob", "make_executor", "run_slurm"]


class SweepJob(Checkpointable):
    """A picklable callable that trains one run of a sweep (see :func:`ppo.sweep.run_one`)."""

    def __call__(self, task: dict) -> dict:
        return run_one(task)

    def checkpoint(self, task: dict) -> DelayedSubmission:  # type: ignore[override]
        """Called by submitit on timeout/preemption: free the run and requeue the same call."""
        release_lock(os.path.join(task["run_dir"], LOCK))
        return DelayedSubmission(self, task)


def make_executor(sweep_dir: str, name: str, options: dict) -> Any:
    """A ``submitit.AutoExecutor`` in ``SWEEP/submitit`` with the sweep's SLURM options."""
    executor = submitit.AutoExecutor(folder=os.path.join(sweep_dir, "submitit", "%j"), cluster=options.get("cluster"))
    params = {
        "name": f"sweep-{name}",
        "timeout_min": options.get("time_min"),
        "cpus_per_task": options.get("cpus_per_task"),
        "mem_gb": float(options["mem_gb"]) if options.get("mem_gb") is not None else None,
        "slurm_partition": options.get("partition"),
        "slurm_array_parallelism": options.get("array_parallelism"),
    }
    executor.update_parameters(**{k: v for k, v in params.items() if v is not None})
    return executor


def run_slurm(tasks: list[dict], sweep_dir: str, name: str, options: dict, progress: Any, initial_done: int,
              wait: bool = True, poll_s: Optional[float] = None) -> dict[str, dict]:
    """Submit one array job per run and (``wait``) follow them to the end; returns per-run results."""
    results: dict[str, dict] = {}
    if not tasks:
        return results
    executor = make_executor(sweep_dir, name, options)
    jobs = executor.map_array(SweepJob(), tasks)
    atomic_write_json(os.path.join(sweep_dir, "submitit", "jobs.json"),
                      {"submitted": time.strftime("%Y-%m-%dT%H:%M:%S"),
                       "jobs": {t["name"]: j.job_id for t, j in zip(tasks, jobs)}})
    if not wait:
        for t, j in zip(tasks, jobs):
            results[t["name"]] = {"name": t["name"], "status": "submitted", "job_id": j.job_id}
        return results
    if poll_s is None:
        poll_s = 0.5 if options.get("cluster") == "local" else 15.0
    pending = dict(zip((t["name"] for t in tasks), zip(tasks, jobs)))
    done = initial_done
    while pending:
        for key, (task, job) in list(pending.items()):
            if not job.done():
                continue
            del pending[key]
            try:
                result = job.result()
            except Exception as e:  # the job itself died (time limit without requeue, OOM kill, node failure)
                error = f"{type(e).__name__}: {e}"
                if not os.path.exists(os.path.join(task["run_dir"], DONE)):
                    atomic_write_text(os.path.join(task["run_dir"], ERROR),
                                      f"submitit job {job.job_id} failed:\n{e}\n")
                result = {"name": key, "status": "failed", "error": error.splitlines()[0]}
            results[key] = result
            done += result.get("status") == "done"
        failed = sum(r.get("status") == "failed" for r in results.values())
        progress.update(done, _count_running(t for t, _ in pending.values()), failed)
        if pending:
            time.sleep(poll_s)
    return results

