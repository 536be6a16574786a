"""The interface every sweep backend implements, and the progress bar they all report to.

A backend gets the jobs of the runs still to do (:meth:`ppo.sweeps.spec.RunPlan.job` dicts), has
each run by :func:`ppo.sweeps.worker.run_one` somewhere (this process, a process pool, SLURM), and
returns run_one's result per run name. It reports every result to the :class:`Progress` as it
arrives. Runs held by another process come back ``busy``; :func:`ppo.sweeps.runner.run_sweep`
waits for them and hands back the ones whose holder stopped without finishing.
"""

from __future__ import annotations

import abc
import os
from typing import Any, Iterable

from ..locks import lock_holder_alive
from .layout import LOCK

__all__ = ["Backend", "Progress", "count_running"]


class Progress:
    """A tqdm bar over the runs of a sweep: done / running / failed (a no-op when disabled)."""

    def __init__(self, total: int, initial_done: int, enabled: bool) -> None:
        self.bar: Any = None
        if enabled:
            from tqdm import tqdm  # optional until a bar is drawn

            self.bar = tqdm(total=total, initial=initial_done, desc="sweep", unit="run", dynamic_ncols=True)
        self.initial_done = initial_done
        self.statuses: dict[str, str] = {}  # run name -> status of its latest result
        self.running = 0

    @property
    def done(self) -> int:
        return self.initial_done + sum(s == "done" for s in self.statuses.values())

    @property
    def failed(self) -> int:
        return sum(s == "failed" for s in self.statuses.values())

    def record(self, result: dict) -> None:
        """A run's result arrived (a later result of the same run replaces the earlier one)."""
        before = self.done
        self.statuses[result["name"]] = result["status"]
        if self.bar is not None:
            self.bar.update(self.done - before)
            self.bar.set_postfix(running=self.running, failed=self.failed)

    def set_running(self, running: int) -> None:
        if self.bar is not None and running != self.running:
            self.bar.set_postfix(running=running, failed=self.failed)
        self.running = running

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def count_running(jobs: Iterable[dict]) -> int:
    """How many of these runs a live process trains now (any process: ours or another sweep's)."""
    return sum(lock_holder_alive(os.path.join(job["run_dir"], LOCK)) for job in jobs)


class Backend(abc.ABC):
    """Runs sweep jobs; see the module docstring."""

    #: torch threads per run (``job["threads"]``) unless the config sets ``train.num_threads``.
    threads_per_run: int = 1
    #: Whether :meth:`run` returns final results (False: it only submits, results are ``submitted``).
    waits: bool = True

    @abc.abstractmethod
    def run(self, jobs: list[dict], progress: Progress) -> dict[str, dict]:
        """Run every job; returns ``{run name: result of run_one}`` (every job's name is a key)."""
