"""Segment aggregation: reduce the rows of ``values [R, F]`` into ``num_segments`` segments.

``aggregate(values, index, num_segments, reduce)`` returns ``[num_segments, F]`` where row ``s``
is the ``reduce`` (``sum | mean | max | min``) of the rows ``r`` with ``index[r] == s``.
Empty segments give 0 for every reduction (never ``inf`` or NaN), as graph_nets'
``unsorted_segment_min_or_zero``. Gradients: sum/mean spread the gradient to every row; max/min
send it to the arg-extreme rows (split evenly between ties).

Backends
--------
``"torch"`` (default): native ``index_add_`` / ``scatter_reduce_``. ``"scatter"``: the
``torch_scatter`` package (``pip install graphblocks[scatter]``), which may be faster on GPU; on
CPU the two are within about 20 %. Choose per call (``backend=``), for a block of code
(``with aggregation_backend("scatter"): ...``), for the process (``set_aggregation_backend``), or
with the environment variable ``GRAPHBLOCKS_AGGREGATION_BACKEND`` read at import.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
from typing import Iterator, Literal, Optional

import torch
from torch import Tensor

__all__ = [
    "AGGREGATION_BACKENDS",
    "AggregationError",
    "segment_counts",
    "REDUCERS",
    "Reducer",
    "aggregate",
    "aggregation_backend",
    "get_aggregation_backend",
    "scatter_available",
    "set_aggregation_backend",
]

Reducer = Literal["sum", "mean", "max", "min"]
REDUCERS: tuple[str, ...] = ("sum", "mean", "max", "min")
AGGREGATION_BACKENDS: tuple[str, ...] = ("torch", "scatter")


class AggregationError(ValueError):
    """Bad arguments to :func:`aggregate` (the message names the argument)."""


def scatter_available() -> bool:
    """Whether the optional ``torch_scatter`` package can be imported."""
    return importlib.util.find_spec("torch_scatter") is not None


def _check_backend(name: str) -> str:
    if name not in AGGREGATION_BACKENDS:
        raise AggregationError(f"backend: expected one of {list(AGGREGATION_BACKENDS)}, got {name!r}")
    if name == "scatter" and not scatter_available():
        raise AggregationError(
            "backend: 'scatter' needs the torch_scatter package "
            "(pip install --no-build-isolation torch-scatter, or the [scatter] extra)"
        )
    return name


_backend: str = _check_backend(os.environ.get("GRAPHBLOCKS_AGGREGATION_BACKEND", "torch"))


def get_aggregation_backend() -> str:
    """The backend :func:`aggregate` uses when none is given."""
    return _backend


def set_aggregation_backend(name: str) -> None:
    """Set the process-wide default backend: ``"torch"`` or ``"scatter"``."""
    global _backend
    _backend = _check_backend(name)


@contextlib.contextmanager
def aggregation_backend(name: str) -> Iterator[None]:
    """Use backend ``name`` inside a ``with`` block, then restore the previous one."""
    global _backend
    previous = _backend
    _backend = _check_backend(name)
    try:
        yield
    finally:
        _backend = previous


def segment_counts(index: Tensor, num_segments: int, dtype: torch.dtype) -> Tensor:
    """``[num_segments]`` number of rows in each segment, as ``dtype``."""
    return torch.bincount(index, minlength=num_segments).to(dtype)


def _torch_aggregate(values: Tensor, index: Tensor, num_segments: int, reduce: str,
                     counts: Optional[Tensor]) -> Tensor:
    out_shape = (num_segments,) + tuple(values.shape[1:])
    if reduce in ("sum", "mean"):
        out = values.new_zeros(out_shape).index_add_(0, index, values)
        if reduce == "mean":
            if counts is None:
                counts = segment_counts(index, num_segments, values.dtype)
            out = out / counts.clamp(min=1).view((-1,) + (1,) * (values.dim() - 1))
        return out
    # max / min: zeros where a segment is empty, because include_self=False keeps the initial
    # value only for segments that receive no row.
    expanded = index.view((-1,) + (1,) * (values.dim() - 1)).expand_as(values)
    op = "amax" if reduce == "max" else "amin"
    return values.new_zeros(out_shape).scatter_reduce(0, expanded, values, op, include_self=False)


def _scatter_aggregate(values: Tensor, index: Tensor, num_segments: int, reduce: str) -> Tensor:
    import torch_scatter

    return torch_scatter.scatter(values, index, dim=0, dim_size=num_segments, reduce=reduce)


def aggregate(
    values: Tensor,
    index: Tensor,
    num_segments: int,
    reduce: str = "sum",
    *,
    backend: Optional[str] = None,
    counts: Optional[Tensor] = None,
) -> Tensor:
    """Reduce ``values [R, ...]`` into ``[num_segments, ...]`` by the segment ids ``index [R]``.

    Args:
        values: ``[R, F...]`` floating tensor.
        index: ``[R]`` int64 segment id of each row, in ``[0, num_segments)``; need not be sorted.
        num_segments: number of output rows (segments without rows give 0).
        reduce: ``"sum" | "mean" | "max" | "min"``.
        backend: ``"torch" | "scatter"``; ``None`` uses :func:`get_aggregation_backend`.
        counts: optional precomputed ``[num_segments]`` row counts (float), used by ``mean``.

    Returns:
        ``[num_segments, F...]`` tensor of ``values.dtype``.
    """
    if reduce not in REDUCERS:
        raise AggregationError(f"reduce: expected one of {list(REDUCERS)}, got {reduce!r}")
    if index.dim() != 1 or index.shape[0] != values.shape[0]:
        raise AggregationError(
            f"index: expected shape [{values.shape[0]}] (one segment id per row of values), "
            f"got {tuple(index.shape)}"
        )
    if index.dtype != torch.int64:
        raise AggregationError(f"index: expected dtype torch.int64, got {index.dtype}")
    name = _backend if backend is None else _check_backend(backend)
    if name == "scatter":
        return _scatter_aggregate(values, index, num_segments, reduce)
    return _torch_aggregate(values, index, num_segments, reduce, counts)
