"""The local backend: runs on this machine, ``workers`` at once in a spawn-context process pool.

Each worker process uses one torch thread and exits when the sweep process dies (its runs' last
checkpoints are safe; their locks become stale). ``workers = 0`` trains in this process, one run
after the other. A worker that dies abruptly (killed, out of memory) breaks the pool: its run is
marked failed (``error.txt``) and the runs that had not started go to a new pool.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import threading
import time
from concurrent.futures.process import BrokenProcessPool
from typing import Callable

import torch

from ..locks import lock_holder_alive
from .backend import Backend, Progress, count_running
from .layout import LOCK, is_done, write_error
from .worker import run_one

__all__ = ["LocalBackend"]

#: How often the sweep process looks at its workers (and redraws the bar).
_POLL_S = 1.0
#: How often a worker checks that the sweep process is still alive.
_WATCH_PARENT_S = 0.5


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)  # the sweep process died: stop training too (its checkpoints are safe)
        time.sleep(_WATCH_PARENT_S)


def _worker_init(parent: int) -> None:
    torch.set_num_threads(1)
    with contextlib.suppress(RuntimeError):  # set already (interop threads can be set once)
        torch.set_num_interop_threads(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


class LocalBackend(Backend):
    """``workers`` runs at once in worker processes (0: in this process)."""

    def __init__(self, workers: int = 1) -> None:
        self.workers = workers

    def run(self, jobs: list[dict], progress: Progress) -> dict[str, dict]:
        results: dict[str, dict] = {}

        def record(result: dict) -> None:
            results[result["name"]] = result
            progress.record(result)

        if self.workers <= 0:
            for job in jobs:
                progress.set_running(1)
                record(run_one(job))
            progress.set_running(0)
            return results
        todo = list(jobs)
        for _ in range(len(jobs) + 1):  # a new pool after a worker died abruptly
            if not todo:
                break
            broken = self._run_pool(todo, record, progress)
            todo = []
            for job in broken:  # which of them was running when the worker died? its lock is now stale
                lock = os.path.join(job["run_dir"], LOCK)
                if is_done(job["run_dir"]):
                    record({"name": job["name"], "status": "done", "skipped": False})
                elif os.path.exists(lock) and not lock_holder_alive(lock):
                    error = "the worker process died abruptly (killed, out of memory, or a crash)"
                    write_error(job["run_dir"], error)
                    with contextlib.suppress(FileNotFoundError):
                        os.remove(lock)
                    record({"name": job["name"], "status": "failed", "error": error})
                else:
                    todo.append(job)
        for job in todo:
            record({"name": job["name"], "status": "failed", "error": "the worker pool broke repeatedly"})
        return results

    def _run_pool(self, jobs: list[dict], record: Callable[[dict], None], progress: Progress) -> list[dict]:
        """One process pool over ``jobs``; returns the jobs lost when the pool broke."""
        ctx = multiprocessing.get_context("spawn")
        broken: list[dict] = []
        with cf.ProcessPoolExecutor(
            max_workers=min(self.workers, len(jobs)), mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
        ) as pool:
            futures = {pool.submit(run_one, job): job for job in jobs}
            pending = set(futures)
            while pending:
                finished, pending = cf.wait(pending, timeout=_POLL_S, return_when=cf.FIRST_COMPLETED)
                for future in finished:
                    job = futures[future]
                    try:
                        record(future.result())
                    except BrokenProcessPool:
                        broken.append(job)
                    except Exception as e:  # e.g. a result that could not be pickled
                        record({"name": job["name"], "status": "failed", "error": f"{type(e).__name__}: {e}"})
                progress.set_running(count_running(futures[f] for f in pending))
        return broken
