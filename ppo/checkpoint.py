"""Atomic file writes and checkpoint files.

Every file that a killed run could leave half-written goes through a temporary file in the same
directory and ``os.replace`` (atomic on POSIX): a reader sees the old file or the new one. A
temporary file left by a killed process (``NAME.tmp<pid>``) is removed by
:func:`remove_stale_temporaries` once that process is gone.

Checkpoints keep one previous version: :func:`save_checkpoint` moves ``checkpoint.pt`` to
``checkpoint.prev.pt`` before the new one takes its place, and :func:`read_checkpoint` falls back
to the previous one (with a warning) when the latest is missing, empty, truncated or not a ppo
checkpoint (a disk that filled up, a copy that was cut short, a file overwritten by hand).
"""

from __future__ import annotations

import io
import json
import os
import re
import warnings
from typing import Any, Optional, Union

import torch

from .errors import CheckpointError

__all__ = [
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "load_checkpoint",
    "previous_checkpoint_path",
    "read_checkpoint",
    "read_json",
    "remove_stale_temporaries",
    "save_checkpoint",
]

#: The keys every checkpoint of :class:`ppo.Trainer` holds (a file without them is not one).
CHECKPOINT_KEYS = ("format", "config", "iteration", "model", "optimizer", "rng")

#: The temporary files of the atomic writers: ``NAME.EXT.tmp<pid>`` (this module), ``NAME.png.tmp<pid>.png``
#: (ppo.plots) and ``.STEM.tmp<pid>.SUFFIX`` (swarm.render); group 1 is the writer's pid.
_TEMPORARIES = (
    re.compile(r"^[^.].*\.[A-Za-z0-9]+\.tmp(\d+)$"),
    re.compile(r"^.+\.png\.tmp(\d+)\.png$"),
    re.compile(r"^\..+\.tmp(\d+)\.[A-Za-z0-9]+$"),
)


def atomic_write_bytes(path: str, data: bytes, previous: Optional[str] = None) -> None:
    """Write ``data`` to ``path`` through ``path.tmp<pid>`` + fsync + ``os.replace``.

    ``previous``: first move the old ``path`` there (the one-step history of checkpoints).
    """
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if previous is not None and os.path.exists(path):
            os.replace(path, previous)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):  # the write or the replace failed (disk full, a directory at path)
            os.remove(tmp)


def atomic_write_text(path: str, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def read_json(path: str) -> Any:
    """The JSON value in ``path``, or None when the file is missing or unreadable (e.g. being written)."""
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def previous_checkpoint_path(path: str) -> str:
    """``checkpoint.pt`` -> ``checkpoint.prev.pt``: where :func:`save_checkpoint` keeps the previous one."""
    root, ext = os.path.splitext(path)
    return f"{root}.prev{ext}"


def save_checkpoint(path: str, state: dict) -> None:
    """``torch.save`` the state dict to memory, then write it atomically, keeping the old file as
    :func:`previous_checkpoint_path`.

    Killed between the two renames, only the previous checkpoint is left, and :func:`read_checkpoint`
    resumes from it (a run resumed from any of its checkpoints continues exactly).
    """
    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write_bytes(path, buffer.getvalue(), previous=previous_checkpoint_path(path))


def load_checkpoint(path: str, map_location: Union[str, torch.device] = "cpu") -> dict:
    """Load a checkpoint written by :func:`save_checkpoint`, every tensor onto ``map_location``.

    A checkpoint written on one device loads on any other (``"cpu"`` on a machine without CUDA).
    RNG states are tensors too and land on ``map_location``; ``Generator.set_state`` and
    ``torch.set_rng_state`` want them on the CPU (``.cpu()`` them, as :meth:`ppo.Trainer.load_state_dict` does).
    Raises :class:`ppo.CheckpointError` naming the file when it is empty, truncated or not a checkpoint.
    """
    if os.path.isdir(path):
        raise CheckpointError(f"{path}: is a directory, expected a checkpoint file")
    with open(path, "rb") as f:  # an OSError here is the file system's (permissions), not the file's
        data = f.read()
    if not data:
        raise CheckpointError(f"{path}: is empty (its write was cut short)")
    try:
        # weights_only=False: the checkpoint holds RNG states and plain Python containers we wrote.
        state = torch.load(io.BytesIO(data), map_location=map_location, weights_only=False)
    except Exception as e:  # noqa: BLE001 - RuntimeError (zip reader), EOFError, UnpicklingError...: a bad file
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{path}: is truncated or not a checkpoint ({reason})") from None
    missing = [k for k in CHECKPOINT_KEYS if not isinstance(state, dict) or k not in state]
    if missing:
        raise CheckpointError(f"{path}: is not a ppo checkpoint (it lacks {missing})")
    return state


def read_checkpoint(path: str, map_location: Union[str, torch.device] = "cpu") -> tuple[dict, str]:
    """``(state, file)``: :func:`load_checkpoint` of ``path``, or of the previous checkpoint with a
    warning when ``path`` is missing or damaged.

    Raises :class:`ppo.CheckpointError` naming the files and what to do when neither can be read,
    ``FileNotFoundError`` when neither exists.
    """
    previous = previous_checkpoint_path(path)
    if not os.path.exists(path) and not os.path.exists(previous):
        raise FileNotFoundError(path)
    try:
        if not os.path.exists(path):
            raise CheckpointError(f"{path}: is missing")
        return load_checkpoint(path, map_location), path
    except CheckpointError as latest:
        if not os.path.exists(previous):
            raise CheckpointError(
                f"{latest}; there is no previous checkpoint ({previous}) to fall back to: "
                "move the file away to start the run over, or use another directory"
            ) from None
        try:
            state = load_checkpoint(previous, map_location)
        except CheckpointError as older:
            raise CheckpointError(
                f"{latest}, and the previous one too: {older}; move both away to start the run "
                "over, or use another directory"
            ) from None
        warnings.warn(
            f"{latest}; using the previous checkpoint {previous} (iteration {state['iteration']})", stacklevel=2
        )
        return state, previous


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_temporaries(directory: str) -> list[str]:
    """Remove the temporary files (``*.tmp<pid>``) that processes no longer alive left in ``directory``;
    returns their names. Files of live processes (an evaluation writing its JSON) are left alone."""
    removed: list[str] = []
    try:
        names = sorted(os.listdir(directory))
    except FileNotFoundError:
        return removed
    for name in names:
        pids = [int(m.group(1)) for m in (r.match(name) for r in _TEMPORARIES) if m is not None]
        if not pids or pids[0] == os.getpid() or _process_alive(pids[0]):
            continue
        path = os.path.join(directory, name)
        if os.path.isfile(path):
            os.remove(path)
            removed.append(name)
    return removed
