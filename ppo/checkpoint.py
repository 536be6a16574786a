"""Atomic file writes and checkpoint files.

Every file that a killed run could leave half-written goes through a temporary file in the same
directory and ``os.replace`` (atomic on POSIX): a reader sees the old file or the new one.
"""

from __future__ import annotations

import io
import json
import os
from typing import Any, Union

import torch

__all__ = ["atomic_write_bytes", "atomic_write_json", "atomic_write_text", "load_checkpoint", "read_json",
           "save_checkpoint"]


def atomic_write_bytes(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` through ``path.tmp<pid>`` + fsync + ``os.replace``."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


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


def save_checkpoint(path: str, state: dict) -> None:
    """``torch.save`` the state dict to memory, then write it atomically."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path: str, map_location: Union[str, torch.device] = "cpu") -> dict:
    """Load a checkpoint written by :func:`save_checkpoint`, every tensor onto ``map_location``.

    A checkpoint written on one device loads on any other (``"cpu"`` on a machine without CUDA).
    RNG states are tensors too and land on ``map_location``; ``Generator.set_state`` and
    ``torch.set_rng_state`` want them on the CPU (``.cpu()`` them, as :meth:`ppo.Trainer.load_state_dict` does).
    """
    # weights_only=False: the checkpoint holds RNG states and plain Python containers we wrote.
    return torch.load(path, map_location=map_location, weights_only=False)
