"""ppo.sweeps in other processes: SIGKILL of a running sweep loses nothing; the submitit backend.

Both tests start real Python processes (a few seconds each).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from test_sweep import TINY_BASE

from ppo.checkpoint import load_checkpoint
from ppo.locks import lock_holder_alive
from ppo.sweeps import DONE, LOCK, read_metrics, run_sweep

pytestmark = pytest.mark.slow  # real processes: about 10-20 s each on 2 busy cores

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    env["OMP_NUM_THREADS"] = "1"
    return env


def test_sigkill_then_rerun_loses_nothing(tmp_path):
    iterations = 40  # the killed run's rest outlasts the worker's parent check (0.5 s) on an idle machine
    body = "seeds = [0, 1]\n" + TINY_BASE.replace(
        '"train.num_iterations" = 2', f'"train.num_iterations" = {iterations}'
    )
    body = body.replace('"train.eval_every" = 1', '"train.eval_every" = 0') + '"train.checkpoint_every" = 1\n'
    spec = tmp_path / "kill.toml"
    spec.write_text(body)
    out = tmp_path / "sweep"
    code = (
        f"from ppo.sweeps import main; import sys; sys.exit(main(['sweep', {str(spec)!r}, '--out', {str(out)!r}, "
        "'--workers', '1', '--no-progress']))"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    finished = partial = None
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None:
            dirs = [os.path.join(out, d) for d in os.listdir(out)] if out.exists() else []
            done = [d for d in dirs if os.path.exists(os.path.join(d, DONE))]
            started = [d for d in dirs if d not in done and os.path.exists(os.path.join(d, "checkpoint.pt"))]
            if done and started:
                finished, partial = done[0], started[0]
                break
            time.sleep(0.01)
        holder = json.load(open(os.path.join(partial, LOCK)))["pid"] if partial else None
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert finished and partial, (
        f"no moment with one run done and one in progress: {proc.stderr.read().decode()[-2000:]}"
    )

    # the orphaned worker notices that the sweep died and stops; its lock is then stale
    deadline = time.time() + 20
    while time.time() < deadline and lock_holder_alive(os.path.join(partial, LOCK)):
        time.sleep(0.05)
    assert not lock_holder_alive(os.path.join(partial, LOCK)), f"worker {holder} still alive"
    done_before = open(os.path.join(finished, DONE)).read()
    stamps = {n: os.stat(os.path.join(finished, n)).st_mtime_ns for n in (DONE, "checkpoint.pt", "metrics.csv")}
    at_kill = load_checkpoint(os.path.join(partial, "checkpoint.pt"))["iteration"]
    # killed mid-training, or after the last checkpoint while the final evaluation ran (no DONE yet)
    assert 1 <= at_kill <= iterations

    # A worker checks its parent every 0.5 s: one that was about to finish may still write DONE
    # (nothing lost either way); otherwise the rerun resumes the run where it stopped.
    finished_by_orphan = os.path.exists(os.path.join(partial, DONE))
    result = run_sweep(str(spec), out=str(out), workers=0, progress=False)
    status = {r["name"]: r for r in result["runs"]}
    assert status[os.path.basename(finished)]["skipped"] is True
    assert status[os.path.basename(partial)]["status"] == "done"
    if finished_by_orphan:
        assert status[os.path.basename(partial)]["skipped"] is True
    else:
        assert status[os.path.basename(partial)]["resumed_from"] >= at_kill  # resumed, not restarted
    # the finished run was not retrained
    assert open(os.path.join(finished, DONE)).read() == done_before
    assert {n: os.stat(os.path.join(finished, n)).st_mtime_ns for n in stamps} == stamps
    # every run done exactly once, with each iteration logged once
    for d in (finished, partial):
        assert json.load(open(os.path.join(d, DONE)))["iteration"] == iterations
        assert [int(r["iteration"]) for r in read_metrics(os.path.join(d, "metrics.csv"))] == list(
            range(1, iterations + 1)
        )
        assert not os.path.exists(os.path.join(d, LOCK))
    assert sorted(os.listdir(out)) == sorted(
        [os.path.basename(finished), os.path.basename(partial), "aggregate.csv", "spec.toml", "summary.csv"]
        + ["sweep.json"]
    )


def test_two_sweeps_on_one_spec_share_the_runs_and_both_report_all_done(tmp_path):
    # Sweep A trains the first run in its own process (--workers 0) and is stopped (SIGSTOP: alive,
    # holding the lock) until sweep B (a worker pool) has trained the other two and waits for it.
    spec = tmp_path / "shared.toml"
    spec.write_text("seeds = [0, 1, 2]\n" + TINY_BASE)
    out = tmp_path / "sweep"

    def sweep(workers: int) -> subprocess.Popen:
        code = (
            f"from ppo.sweeps import main; import sys; sys.exit(main(['sweep', {str(spec)!r}, '--out', "
            f"{str(out)!r}, '--workers', '{workers}', '--no-progress']))"
        )
        return subprocess.Popen(
            [sys.executable, "-c", code],
            cwd=ROOT,
            env=_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )

    def runs() -> list:
        return [d for d in out.iterdir() if d.is_dir()] if out.exists() else []

    def wait_for(condition, what: str) -> None:
        deadline = time.time() + 120
        while not condition():
            assert time.time() < deadline, f"timed out waiting for {what}"
            time.sleep(0.02)

    a = sweep(0)
    b = None
    try:
        wait_for(lambda: any(lock_holder_alive(str(d / LOCK)) for d in runs()), "A's lock")
        first = next(d for d in runs() if lock_holder_alive(str(d / LOCK)))
        a.send_signal(signal.SIGSTOP)
        b = sweep(1)
        others = lambda: [d for d in runs() if d != first]  # noqa: E731
        wait_for(lambda: len(others()) == 2 and all((d / DONE).exists() for d in others()), "B's two runs")
        a.send_signal(signal.SIGCONT)
        a_out, _ = a.communicate(timeout=120)
        b_out, _ = b.communicate(timeout=120)
    finally:
        for p in (a, b):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
    assert (a.returncode, b.returncode) == (0, 0), a_out + b_out
    trained_by = {d.name: json.load(open(d / DONE))["pid"] for d in runs()}
    assert len(trained_by) == 3 and trained_by[first.name] == a.pid
    assert a.pid not in [pid for name, pid in trained_by.items() if name != first.name]
    for line in a_out.splitlines():  # A: the two runs B trained are done elsewhere
        if line.startswith(tuple(n for n in trained_by if n != first.name)):
            assert "done (elsewhere)" in line, a_out
    assert "waiting for 1 run that other processes train" in b_out, b_out
    b_first = next(line for line in b_out.splitlines() if line.startswith(first.name))
    assert "done (elsewhere)" in b_first and f"finished by pid {a.pid}" in b_first, b_out
    assert a_out.strip().splitlines()[-2] == b_out.strip().splitlines()[-2] == "3 done"
    for d in runs():  # every run trained once: each iteration logged once
        assert [int(r["iteration"]) for r in read_metrics(str(d / "metrics.csv"))] == [1, 2]


def test_submitit_backend_local_cluster(tmp_path, monkeypatch):
    pytest.importorskip("submitit")
    from submitit.helpers import DelayedSubmission

    from ppo.locks import acquire_lock
    from ppo.sweeps.slurm import SweepJob

    monkeypatch.setenv("PYTHONPATH", ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    spec = tmp_path / "slurm.toml"
    spec.write_text("seeds = [0]\n" + TINY_BASE.replace('"train.num_iterations" = 2', '"train.num_iterations" = 1'))
    out = tmp_path / "sweep"
    options = {
        "cluster": "local",
        "time_min": 5,
        "cpus_per_task": 1,
        "mem_gb": 1,
        "partition": "debug",
        "array_parallelism": 2,
    }
    result = run_sweep(str(spec), out=str(out), backend="slurm", slurm=options, progress=False)
    assert [r["status"] for r in result["runs"]] == ["done"]
    assert all(r["skipped"] is False for r in result["runs"])
    assert os.path.exists(out / "submitit" / "jobs.json")
    again = run_sweep(str(spec), out=str(out), backend="slurm", slurm=options, progress=False)
    assert all(r["skipped"] for r in again["runs"])  # nothing submitted the second time

    # requeue on timeout: checkpoint() frees the run and resubmits the same call
    task = {"run_dir": str(tmp_path / "r"), "name": "r"}
    os.makedirs(task["run_dir"])
    job = SweepJob()
    assert acquire_lock(os.path.join(task["run_dir"], LOCK))
    delayed = job.checkpoint(task)
    assert isinstance(delayed, DelayedSubmission) and delayed.function is job and delayed.args == (task,)
    assert not os.path.exists(os.path.join(task["run_dir"], LOCK))
