"""Regular segment layouts: the fast path of blocks on graphs whose segments all have the same size.

An index ``[R]`` has a *regular layout* of ``k`` rows per segment when it equals
``arange(S).repeat_interleave(k)``: sorted, and every one of the ``S`` segments owns exactly
``k >= 1`` consecutive rows. Fully connected and k-nearest-neighbour graphs with edges sorted by
receiver have it for ``receivers`` (the swarm observations do), and a batch of equally sized graphs
has it for the graph of each node and edge. On such an index

- a segment reduction is a reshape ``[S, k, F]`` and a reduction over ``k`` (no scatter), and
- a gather ``values[index]`` is a broadcast of ``[S, 1, F]`` over ``k`` (no index_select), which
  :class:`~graphblocks.ConcatLinear` adds to its output without materializing it,

so their backward passes are a sum and a broadcast instead of a scatter and a gather.

The blocks detect the layout once per graph structure (:func:`repeat_count`, one host sync),
cache it with ``graph.cached`` (every hop of a ``Stack`` reuses it) and take the generic path for any
other index. Under ``torch.compile`` nothing is detected (no host sync in the compiled region): a
layout cached by an eager call on the same graph is used, else the generic path. Results equal the
generic path up to float rounding. ``with fast_paths(False):`` (or :func:`set_fast_paths`) turns
the fast paths off, for example to time the generic path.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator, Optional

import torch
from torch import Tensor

from .graphs import is_tracing

__all__ = ["fast_paths", "fast_paths_enabled", "graph_repeat_count", "repeat_count", "set_fast_paths"]

_enabled: bool = True


def fast_paths_enabled() -> bool:
    """Whether the blocks take the regular-layout fast paths (default ``True``)."""
    return _enabled


def set_fast_paths(enabled: bool) -> None:
    """Turn the regular-layout fast paths on or off for the process."""
    global _enabled
    if not isinstance(enabled, bool):
        raise TypeError(f"enabled: expected a bool, got {enabled!r}")
    _enabled = enabled


@contextlib.contextmanager
def fast_paths(enabled: bool) -> Iterator[None]:
    """Turn the fast paths on or off inside a ``with`` block, then restore the previous setting."""
    previous = _enabled
    set_fast_paths(enabled)
    try:
        yield
    finally:
        set_fast_paths(previous)


def repeat_count(index: Tensor, num_segments: int) -> Optional[int]:
    """``k`` if ``index [R]`` equals ``arange(num_segments).repeat_interleave(k)`` with ``k >= 1``, else ``None``.

    One host sync (a ``bool`` of an ``[R]`` comparison); none when the length already rules it out.
    """
    rows = index.shape[0]
    if num_segments <= 0 or rows == 0 or rows % num_segments:
        return None
    k = rows // num_segments
    owners = torch.arange(num_segments, device=index.device).unsqueeze(1)
    return k if bool((index.reshape(num_segments, k) == owners).all()) else None


def graph_repeat_count(graph: Any, name: Any, index: Tensor, num_segments: int) -> Optional[int]:
    """:func:`repeat_count` of one index of ``graph``, cached on its structure under ``("repeat_count", name)``.

    ``name`` identifies the index (``"receivers"``, ``("receivers", edge_type)``...). ``None`` when the
    fast paths are off, and under ``torch.compile`` unless an eager call already cached the layout.
    """
    if not _enabled:
        return None
    key = ("repeat_count", name)
    if is_tracing(index):
        # Look the layout up without computing it: the detection is a host sync.
        return graph.peek_cached(key)
    return graph.cached(key, lambda: repeat_count(index, num_segments))
