"""A whole sweep: plan its runs, run those not done on a backend, wait for runs held elsewhere, summarize.

Resuming: rerunning the same sweep skips runs with ``done.json``, resumes the others from their last
checkpoint (``ppo.train`` resumes by itself) and retries failed ones. Killing the sweep at any
moment loses at most the iterations since each run's last checkpoint.

Sweeps cooperate: each run is trained by at most one process at a time (``RUN/lock``,
:mod:`ppo.locks`), so several sweep commands on one spec and sweep directory (on one machine or
several sharing it) take the free runs between them. A run that another process holds comes back
``busy`` from the backend; once its own runs are through, a sweep waits for those holders: a run
they finished is reported ``done (elsewhere)`` (so is a run finished elsewhere before this sweep
got to it), one that failed there ``failed``, and one they left unfinished (killed) is run here.
So every sweep command ends with every run done (exit 0) unless some run failed.
"""

from __future__ import annotations

import os
import re
import time
from typing import Any, Callable, Optional, Sequence, Union

from ..locks import describe_holder, held_by_this_process, lock_holder_alive
from .backend import Backend, Progress
from .layout import ERROR, LOCK, is_done, last_error_line, write_sweep_meta
from .local import LocalBackend
from .spec import RunPlan, SpecError, expand_spec, load_spec
from .summary import format_table, write_summary

__all__ = ["make_backend", "run_sweep"]

#: How often a sweep looks whether the runs that other processes hold are free.
WAIT_POLL_S = 1.0


def make_backend(
    name: str, sweep_dir: str, sweep_name: str, workers: int = 1, slurm: Optional[dict] = None, wait: bool = True
) -> Backend:
    """The backend ``local`` (``workers`` processes) or ``slurm`` (submitit; ``slurm`` holds its options)."""
    if name == "local":
        return LocalBackend(workers)
    if name == "slurm":
        try:
            from .slurm import SlurmBackend  # needs submitit, an optional dependency
        except ImportError as e:
            raise SpecError(f"--backend slurm needs submitit (pip install submitit): {e}") from None
        return SlurmBackend(sweep_dir, sweep_name, slurm, wait=wait)
    raise SpecError(f"--backend: expected local or slurm, got {name!r}")


def run_sweep(
    spec_path: str,
    out: Optional[str] = None,
    workers: int = 1,
    backend: Union[str, Backend] = "local",
    slurm: Optional[dict] = None,
    wait: bool = True,
    progress: bool = True,
    echo: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run (or resume) every run of a sweep; returns ``{"sweep_dir", "runs": [per-run result], "summary"}``.

    ``backend``: ``"local"`` (``workers`` runs at once), ``"slurm"`` (``slurm`` options, see
    :class:`ppo.sweeps.slurm.SlurmBackend`; ``wait``: follow the jobs to the end) or a :class:`Backend`.
    """
    started = time.time()
    spec = load_spec(spec_path)
    plans = expand_spec(spec, out)
    sweep_dir = os.path.abspath(out or spec.default_out)
    if not isinstance(backend, Backend):
        backend = make_backend(backend, sweep_dir, spec.name, workers, slurm, wait)
    os.makedirs(sweep_dir, exist_ok=True)
    write_sweep_meta(
        sweep_dir,
        spec.text,
        {
            "name": spec.name,
            "spec": os.path.abspath(spec_path),
            "grid": {a.key: a.label for a in spec.axes},
            "seeds": sorted({p.params["seed"] for p in plans}),
            "evaluate": spec.evaluate,
            "runs": [p.name for p in plans],
        },
    )
    jobs = [p.job(spec.evaluate, backend.threads_per_run) for p in plans]
    todo = [job for job in jobs if not is_done(job["run_dir"])]
    initial = len(jobs) - len(todo)
    echo(f"sweep {spec.name}: {len(jobs)} runs in {sweep_dir} ({initial} done, {len(todo)} to run)")
    orphans = _orphaned_runs(sweep_dir, plans)
    if orphans:
        echo(
            f"note: {len(orphans)} run director{'y' if len(orphans) == 1 else 'ies'} in {sweep_dir} "
            f"match a run's grid values but not its config hash (the spec's base or ppo's defaults changed), "
            f"e.g. {orphans[0]}; they are kept and not reused"
        )
    bar = Progress(len(jobs), initial, progress and bool(todo))
    try:
        results = backend.run(todo, bar)
        if backend.waits:
            _finish_runs_held_elsewhere(todo, results, backend, bar, started, echo)
    finally:
        bar.close()
    for r in results.values():  # not done when this sweep started, yet done before it ran it: done elsewhere
        if r["status"] == "done" and r.get("skipped"):
            r["elsewhere"] = True
    rows = [results.get(job["name"]) or {"name": job["name"], "status": "done", "skipped": True} for job in jobs]
    summary_path = write_summary(sweep_dir)
    echo(format_table(sweep_dir, rows))
    echo(f"summary: {summary_path}")
    return {"sweep_dir": sweep_dir, "runs": rows, "summary": summary_path}


def _finish_runs_held_elsewhere(
    jobs: list[dict],
    results: dict[str, dict],
    backend: Backend,
    progress: Progress,
    since: float,
    echo: Callable[[str], None],
) -> None:
    """Wait for the holders of the ``busy`` runs, then update their results in place: done there
    (``elsewhere``), failed there (an ``error.txt`` written after ``since``, when this sweep started),
    or else (the holder was killed) run here.

    A run held by this very process (it called run_sweep while holding the lock) stays ``busy``:
    waiting for ourselves would never end.
    """
    by_name = {job["name"]: job for job in jobs}
    announced = False
    while True:
        busy = [
            by_name[name]
            for name, r in results.items()
            if r["status"] == "busy" and not held_by_this_process(r.get("holder"))
        ]
        if not busy:
            return
        if not announced:
            holders = sorted({describe_holder(results[job["name"]].get("holder")) for job in busy})
            echo(
                f"waiting for {len(busy)} run{'s' if len(busy) > 1 else ''} that other processes train "
                f"({', '.join(holders[:3])}{', ...' if len(holders) > 3 else ''})"
            )
            announced = True
        free = [job for job in busy if not lock_holder_alive(os.path.join(job["run_dir"], LOCK))]
        progress.set_running(len(busy) - len(free))
        if not free:
            time.sleep(WAIT_POLL_S)
            continue
        again = []
        for job in free:
            result = _result_left_by_holder(job, since)
            if result is None:
                again.append(job)
            else:
                results[job["name"]] = result
                progress.record(result)
        results.update(backend.run(again, progress))


def _result_left_by_holder(job: dict, since: float) -> Optional[dict]:
    """What the process that held the run since ``since`` left: done, failed, or None (killed: run it again)."""
    run_dir, name = job["run_dir"], job["name"]
    if is_done(run_dir):
        return {"name": name, "status": "done", "skipped": True}
    try:
        failed_there = os.stat(os.path.join(run_dir, ERROR)).st_mtime >= since
    except FileNotFoundError:
        failed_there = False
    if failed_there:
        return {"name": name, "status": "failed", "error": f"failed in another process: {last_error_line(run_dir)}"}
    return None


def _orphaned_runs(sweep_dir: str, plans: Sequence[RunPlan]) -> list[str]:
    """Run directories named like a planned run but with another config hash."""
    wanted = {p.name for p in plans}
    readable = {p.name.rsplit("-", 1)[0] for p in plans}
    out = []
    for entry in sorted(os.listdir(sweep_dir)):
        stem, _, h = entry.rpartition("-")
        if entry not in wanted and stem in readable and re.fullmatch(r"[0-9a-f]{8}", h):
            out.append(entry)
    return out
