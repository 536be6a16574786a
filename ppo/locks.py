"""Run-directory locks: at most one process trains a run directory at a time.

A lock is a file created with ``O_EXCL`` that holds its owner as JSON: ``pid``, ``host``, the
process start time (``start_time``, to tell a reused pid apart), an optional ``owner`` (a SLURM
job id, shared by a job and its requeued incarnations) and ``time``. A lock is *stale*, and taken
over by the next :func:`acquire_lock`, when its process is gone: a dead or zombie pid (or a reused
one) on this host, or no heartbeat (file mtime, see :class:`Heartbeat`) for ``STALE_AFTER_S``
seconds from another host. A lock file that is missing or unreadable counts as not held.

::

    with holding_lock(os.path.join(run_dir, "lock")):   # LockHeldError when a live process holds it
        train(...)

Sweeps lock every run (``RUN/lock``, :mod:`ppo.sweeps.worker`); nothing here knows about sweeps.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from typing import Iterator, Optional

from .checkpoint import read_json

__all__ = [
    "HEARTBEAT_S",
    "STALE_AFTER_S",
    "Heartbeat",
    "LockHeldError",
    "acquire_lock",
    "describe_holder",
    "held_by_this_process",
    "holding_lock",
    "lock_holder_alive",
    "read_lock",
    "release_lock",
    "slurm_owner",
]

#: A lock from another host is stale when its heartbeat (file mtime) is older than this.
STALE_AFTER_S = 600.0
#: How often :class:`Heartbeat` touches a held lock.
HEARTBEAT_S = 30.0
#: A lock file still without its JSON (its writer is between ``open`` and ``write``) is stale after this.
_UNWRITTEN_STALE_S = 10.0
#: A ``.break`` guard older than this was left by a process that died while breaking a lock.
_BREAK_GUARD_STALE_S = 30.0


class LockHeldError(RuntimeError):
    """A live process holds the lock at ``path`` (its JSON in ``holder``)."""

    def __init__(self, path: str, holder: Optional[dict]) -> None:
        self.path, self.holder = path, holder
        super().__init__(f"{path}: locked by {describe_holder(holder)}")


def _proc_stat(pid: int) -> Optional[list[str]]:
    """The fields of ``/proc/PID/stat`` after the command name (Linux only; None elsewhere or when gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        return stat[stat.rindex(")") + 2 :].split()
    except (OSError, ValueError):
        return None


def _proc_start_time(pid: int) -> Optional[str]:
    """The process start time in clock ticks since boot (field 22 of stat), to tell reused pids apart."""
    fields = _proc_stat(pid)
    return fields[19] if fields is not None and len(fields) > 19 else None


def _proc_state(pid: int) -> Optional[str]:
    fields = _proc_stat(pid)
    return fields[0] if fields else None


def slurm_owner() -> Optional[str]:
    """The SLURM job (array task) id of this process, shared by a job and its requeued incarnations."""
    job = os.environ.get("SLURM_ARRAY_JOB_ID")
    if job and os.environ.get("SLURM_ARRAY_TASK_ID"):
        return f"slurm-{job}_{os.environ['SLURM_ARRAY_TASK_ID']}"
    job = os.environ.get("SLURM_JOB_ID")
    return f"slurm-{job}" if job else None


def read_lock(path: str) -> Optional[dict]:
    """The holder recorded in the lock file at ``path`` (None: missing or not yet written)."""
    holder = read_json(path)
    return holder if isinstance(holder, dict) else None


def describe_holder(holder: Optional[dict]) -> str:
    """``"pid 123 on host node1"`` (for messages)."""
    if not holder:
        return "another process (its lock file is being written)"
    return f"pid {holder.get('pid')} on host {holder.get('host')}"


def held_by_this_process(holder: Optional[dict]) -> bool:
    return holder is not None and holder.get("pid") == os.getpid() and holder.get("host") == socket.gethostname()


def lock_holder_alive(path: str, stale_after: float = STALE_AFTER_S) -> bool:
    """Whether the lock file at ``path`` is held by a live process (False: missing or stale)."""
    try:
        mtime = os.stat(path).st_mtime
    except (FileNotFoundError, NotADirectoryError):
        return False
    holder = read_lock(path)
    if holder is None:  # being written right now (or its writer died in between): stale once old
        return time.time() - mtime < _UNWRITTEN_STALE_S
    if holder.get("host") != socket.gethostname():
        return time.time() - mtime < stale_after
    pid = int(holder.get("pid", -1))
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by another user
        pass
    if _proc_state(pid) == "Z":
        return False
    recorded, now = holder.get("start_time"), _proc_start_time(pid)
    reused = recorded is not None and now is not None and recorded != now  # the pid is another process now
    return not reused


def acquire_lock(path: str, owner: Optional[str] = None, stale_after: float = STALE_AFTER_S) -> bool:
    """Create the lock file with ``O_EXCL`` (pid, host, start time); take over a stale one.

    Returns False when a live process holds it. ``owner`` (a SLURM job id, :func:`slurm_owner`): a
    lock left by an earlier incarnation of the same job (requeued after its time limit) is taken over.
    """
    me = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "start_time": _proc_start_time(os.getpid()),
        "owner": owner,
        "time": time.time(),
    }
    for _ in range(5):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            holder = read_lock(path)
            same_owner = owner is not None and holder is not None and holder.get("owner") == owner
            if not same_owner and lock_holder_alive(path, stale_after):
                return False
            _break_lock(path, holder)
            continue
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(me))
            f.flush()
            os.fsync(f.fileno())
        return True
    return False


def _break_lock(path: str, expected: Optional[dict]) -> None:
    """Remove a stale lock, guarded by ``path.break`` so two processes never both remove and re-create it."""
    guard = path + ".break"
    try:
        fd = os.open(guard, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        with contextlib.suppress(FileNotFoundError):
            if time.time() - os.stat(guard).st_mtime > _BREAK_GUARD_STALE_S:
                os.remove(guard)
        time.sleep(0.05)
        return
    os.close(fd)
    try:
        if read_lock(path) == expected:  # still the stale lock we looked at
            with contextlib.suppress(FileNotFoundError):
                os.remove(path)
    finally:
        os.remove(guard)


def release_lock(path: str) -> None:
    """Remove the lock file if this process holds it."""
    if held_by_this_process(read_lock(path)):
        with contextlib.suppress(FileNotFoundError):
            os.remove(path)


class Heartbeat:
    """Touch the lock file every ``HEARTBEAT_S`` seconds (other hosts judge staleness by its mtime)."""

    def __init__(self, path: str) -> None:
        self.path, self._stop = path, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            with contextlib.suppress(OSError):
                os.utime(self.path)

    def close(self) -> None:
        self._stop.set()


@contextlib.contextmanager
def holding_lock(path: str, owner: Optional[str] = None, stale_after: float = STALE_AFTER_S) -> Iterator[None]:
    """Hold the lock at ``path`` (with a :class:`Heartbeat`) for the ``with`` block, then release it.

    Raises :class:`LockHeldError` (naming the holder) when a live process holds it.
    """
    if not acquire_lock(path, owner, stale_after):
        raise LockHeldError(path, read_lock(path))
    heartbeat = Heartbeat(path)
    try:
        yield
    finally:
        heartbeat.close()
        release_lock(path)
