"""The SLURM backend: one submitit job array, requeued at the time limit.

Needs ``submitit`` (``pip install submitit``, the ``slurm`` extra); :func:`ppo.sweeps.runner.make_backend`
imports this module only for ``--backend slurm``. Each array task runs
:func:`ppo.sweeps.worker.run_one` on one run. :class:`SweepJob` is a
``submitit.helpers.Checkpointable``: when SLURM signals the time limit (or a preemption),
:meth:`SweepJob.checkpoint` releases the run's lock and returns a ``DelayedSubmission`` of itself
with the same run, so the job is requeued and training resumes from the run's own last checkpoint
(nothing else needs saving). ``cluster="local"`` runs the same jobs as local processes (tests);
``cluster=None`` lets submitit pick SLURM when it is available.
"""

from __future__ import annotations

import os
import time
from typing import Any, Optional

import submitit
from submitit.helpers import Checkpointable, DelayedSubmission

from ..checkpoint import atomic_write_json
from ..locks import release_lock
from .backend import Backend, Progress, count_running
from .layout import LOCK, SUBMITIT, is_done, write_error
from .worker import run_one

__all__ = ["SlurmBackend", "SweepJob", "make_executor"]


class SweepJob(Checkpointable):
    """A picklable callable that trains one run of a sweep (see :func:`ppo.sweeps.worker.run_one`)."""

    def __call__(self, job: dict) -> dict:
        return run_one(job)

    def checkpoint(self, job: dict) -> DelayedSubmission:
        """Called by submitit on timeout/preemption: free the run and requeue the same call."""
        release_lock(os.path.join(job["run_dir"], LOCK))
        return DelayedSubmission(self, job)


def make_executor(sweep_dir: str, name: str, options: dict) -> Any:
    """A ``submitit.AutoExecutor`` in ``SWEEP/submitit`` with the sweep's SLURM options."""
    executor = submitit.AutoExecutor(folder=os.path.join(sweep_dir, SUBMITIT, "%j"), cluster=options.get("cluster"))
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


class SlurmBackend(Backend):
    """One array job per call of :meth:`run`; ``wait``: follow the jobs to the end (else only submit).

    ``options``: ``partition``, ``time_min``, ``cpus_per_task`` (also the torch threads per run),
    ``mem_gb``, ``array_parallelism`` and submitit's ``cluster`` (None: SLURM; "local": processes).
    """

    def __init__(
        self,
        sweep_dir: str,
        name: str,
        options: Optional[dict] = None,
        wait: bool = True,
        poll_s: Optional[float] = None,
    ) -> None:
        self.sweep_dir, self.name, self.options = sweep_dir, name, dict(options or {})
        self.waits = wait
        self.threads_per_run = int(self.options.get("cpus_per_task") or 1)
        self.poll_s = poll_s if poll_s is not None else (0.5 if self.options.get("cluster") == "local" else 15.0)

    def run(self, jobs: list[dict], progress: Progress) -> dict[str, dict]:
        results: dict[str, dict] = {}
        if not jobs:
            return results
        executor = make_executor(self.sweep_dir, self.name, self.options)
        submitted = executor.map_array(SweepJob(), jobs)
        atomic_write_json(
            os.path.join(self.sweep_dir, SUBMITIT, "jobs.json"),
            {
                "submitted": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "jobs": {job["name"]: s.job_id for job, s in zip(jobs, submitted)},
            },
        )
        if not self.waits:
            return {
                job["name"]: {"name": job["name"], "status": "submitted", "job_id": s.job_id}
                for job, s in zip(jobs, submitted)
            }
        pending = {job["name"]: (job, s) for job, s in zip(jobs, submitted)}
        while pending:
            for name, (job, s) in list(pending.items()):
                if not s.done():
                    continue
                del pending[name]
                results[name] = self._result(job, s)
                progress.record(results[name])
            progress.set_running(count_running(job for job, _ in pending.values()))
            if pending:
                time.sleep(self.poll_s)
        return results

    @staticmethod
    def _result(job: dict, submitted: Any) -> dict:
        try:
            return submitted.result()
        except Exception as e:  # the job itself died (time limit without requeue, OOM kill, node failure)
            if not is_done(job["run_dir"]):
                write_error(job["run_dir"], f"submitit job {submitted.job_id} failed:\n{e}\n")
            return {"name": job["name"], "status": "failed", "error": f"{type(e).__name__}: {e}".splitlines()[0]}
