"""Segment aggregation: reduce the rows of ``values [R, F]`` into ``num_segments`` segments.

``aggregate(values, index, num_segments, reduce)`` returns ``[num_segments, F]`` where row ``s``
is the ``reduce`` (``sum | mean | max | min``) of the rows ``r`` with ``index[r] == s``.
Empty segments give 0 for every reduction (never ``inf`` or NaN), as graph_nets'
``unsorted_segment_min_or_zero``. Gradients: sum/mean spread the gradient to every row; max/min
send it to the arg-extreme rows (split evenly between ties).

Backends
--------
``"torch"`` (default): native ``index_add_`` / ``scatter_reduce_``. ``"scatter"``: the
``torch_scatter`` package (``pip install torch-graphblocks[scatter]``), which may be faster on GPU; on
CPU the two are within about 20 %. Choose per call (``backend=``), for a block of code
(``with aggregation_backend("scatter"): ...``), for the process (``set_aggregation_backend``), or
with the environment variable ``GRAPHBLOCKS_AGGREGATION_BACKEND`` read at import.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
from typing import Callable, Iterator, Literal, NamedTuple, Optional, Sequence, Union

import torch
from torch import Tensor

from .errors import InputError

__all__ = [
    "AGGREGATION_BACKENDS",
    "AggregationError",
    "REDUCERS",
    "Reducer",
    "ReducerLike",
    "SegmentReduceFn",
    "aggregate",
    "aggregate_repeated",
    "check_reducer",
    "combine",
    "reducer_needs_counts",
    "segment_counts",
    "aggregation_backend",
    "get_aggregation_backend",
    "scatter_available",
    "set_aggregation_backend",
]

Reducer = Literal["sum", "mean", "max", "min"]
#: A user reducer: ``fn(values [R, F...], index [R], num_segments) -> [num_segments, F...]``.
SegmentReduceFn = Callable[[Tensor, Tensor, int], Tensor]
#: What every ``reducer=`` / ``reduce=`` argument accepts: a built-in name or a :data:`SegmentReduceFn`.
ReducerLike = Union[str, SegmentReduceFn]
AGGREGATION_BACKENDS: tuple[str, ...] = ("torch", "scatter")


class _Builtin(NamedTuple):
    """One row of the reducer table."""

    segment: Callable[[Tensor, Tensor, int, Optional[Tensor]], Tensor]  # native torch: (values, index, S, counts)
    needs_counts: bool  # uses the rows per segment (cached by the blocks): mean divides
    # by them, max/min zero the empty segments with them
    combine: Callable[[Tensor], Tensor]  # elementwise over a stack ``[T, rows, F]`` (hetero type_combine)


class AggregationError(InputError):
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


def check_reducer(reducer: ReducerLike, argument: str = "reducer") -> ReducerLike:
    """``reducer`` if it is a built-in name or a callable, else an error naming ``argument``."""
    if callable(reducer) or (isinstance(reducer, str) and reducer in _REDUCER_TABLE):
        return reducer
    raise AggregationError(
        f"{argument}: expected one of {list(REDUCERS)} or a callable (values, index, num_segments) -> "
        f"[num_segments, ...], got {reducer!r}"
    )


def reducer_needs_counts(reducer: ReducerLike) -> bool:
    """Whether a built-in reducer uses the rows per segment (mean, max, min); user callables count themselves."""
    if not isinstance(reducer, str):
        return False
    check_reducer(reducer)
    return _REDUCER_TABLE[reducer].needs_counts


def reducer_name(reducer: ReducerLike) -> str:
    """A short name for messages and reprs: the built-in name, or the callable's ``__name__``."""
    return reducer if isinstance(reducer, str) else getattr(reducer, "__name__", type(reducer).__name__)


def segment_counts(index: Tensor, num_segments: int, dtype: torch.dtype) -> Tensor:
    """``[num_segments]`` number of rows in each segment, as ``dtype``.

    Written as an ``index_add_`` (not ``bincount``) so that the output shape never depends on the
    data: ``torch.compile`` traces it without a graph break.
    """
    ones = torch.ones(index.shape[0], dtype=dtype, device=index.device)
    return torch.zeros(num_segments, dtype=dtype, device=index.device).index_add_(0, index, ones)


# Every built-in segment reducer takes the same arguments (see _Builtin); sum needs no counts.
def _segment_sum(values: Tensor, index: Tensor, num_segments: int, counts: Optional[Tensor]) -> Tensor:  # noqa: ARG001
    return values.new_zeros((num_segments,) + tuple(values.shape[1:])).index_add_(0, index, values)


def _segment_mean(values: Tensor, index: Tensor, num_segments: int, counts: Optional[Tensor]) -> Tensor:
    if counts is None:
        counts = segment_counts(index, num_segments, values.dtype)
    total = _segment_sum(values, index, num_segments, None)
    return total / counts.clamp(min=1).view((-1,) + (1,) * (values.dim() - 1))


def _segment_extreme(op: str) -> Callable[[Tensor, Tensor, int, Optional[Tensor]], Tensor]:
    # Start from -inf (max) / +inf (min), not 0: the backward of scatter_reduce counts the initial
    # value as one more tie wherever the extreme equals it (even with include_self=False), so a
    # zero start lost part of the gradient of segments whose max was exactly 0.
    fill = float("-inf") if op == "amax" else float("inf")

    def reduce(values: Tensor, index: Tensor, num_segments: int, counts: Optional[Tensor]) -> Tensor:
        expanded = index.view((-1,) + (1,) * (values.dim() - 1)).expand_as(values)
        out = values.new_full((num_segments,) + tuple(values.shape[1:]), fill)
        out = out.scatter_reduce(0, expanded, values, op, include_self=False)
        # Zeros where a segment is empty: include_self=False keeps the initial value only there.
        if counts is None:
            counts = segment_counts(index, num_segments, values.dtype)
        return out.masked_fill((counts == 0).view((-1,) + (1,) * (values.dim() - 1)), 0)

    return reduce


# The one reducer table: every block, `aggregate` and hetero `type_combine` look names up here, so an
# unknown name fails everywhere the same way instead of falling through to some default.
_REDUCER_TABLE: dict[str, _Builtin] = {
    "sum": _Builtin(_segment_sum, False, lambda stacked: stacked.sum(0)),
    "mean": _Builtin(_segment_mean, True, lambda stacked: stacked.mean(0)),
    "max": _Builtin(_segment_extreme("amax"), True, lambda stacked: stacked.amax(0)),
    "min": _Builtin(_segment_extreme("amin"), True, lambda stacked: stacked.amin(0)),
}
REDUCERS: tuple[str, ...] = tuple(_REDUCER_TABLE)


def _scatter_aggregate(values: Tensor, index: Tensor, num_segments: int, reduce: str) -> Tensor:
    import torch_scatter

    out: Tensor = torch_scatter.scatter(values, index, dim=0, dim_size=num_segments, reduce=reduce)
    return out


def aggregate(
    values: Tensor,
    index: Tensor,
    num_segments: int,
    reduce: ReducerLike = "sum",
    *,
    backend: Optional[str] = None,
    counts: Optional[Tensor] = None,
) -> Tensor:
    """Reduce ``values [R, ...]`` into ``[num_segments, ...]`` by the segment ids ``index [R]``.

    Args:
        values: ``[R, F...]`` floating tensor.
        index: ``[R]`` int64 segment id of each row, in ``[0, num_segments)``; need not be sorted.
        num_segments: number of output rows (segments without rows give 0).
        reduce: ``"sum" | "mean" | "max" | "min"``, or a callable
            ``fn(values, index, num_segments) -> [num_segments, F...]`` (its output shape is checked).
        backend: ``"torch" | "scatter"`` for the built-in names; ``None`` uses
            :func:`get_aggregation_backend`.
        counts: optional precomputed ``[num_segments]`` row counts (float), used by ``mean`` (and by
            ``max``/``min`` to find the empty segments).

    Returns:
        ``[num_segments, F...]`` tensor of ``values.dtype``.
    """
    check_reducer(reduce, "reduce")
    if index.dim() != 1 or index.shape[0] != values.shape[0]:
        raise AggregationError(
            f"index: expected shape [{values.shape[0]}] (one segment id per row of values), got {tuple(index.shape)}"
        )
    if index.dtype != torch.int64:
        raise AggregationError(f"index: expected dtype torch.int64, got {index.dtype}")
    if not isinstance(reduce, str):
        return _user_aggregate(reduce, values, index, num_segments)
    name = _backend if backend is None else _check_backend(backend)
    if name == "scatter":
        return _scatter_aggregate(values, index, num_segments, reduce)
    return _REDUCER_TABLE[reduce].segment(values, index, num_segments, counts)


def _user_aggregate(fn: SegmentReduceFn, values: Tensor, index: Tensor, num_segments: int) -> Tensor:
    out = fn(values, index, num_segments)
    expected = (num_segments,) + tuple(values.shape[1:])
    if not isinstance(out, Tensor) or tuple(out.shape) != expected:
        got = f"shape {tuple(out.shape)}" if isinstance(out, Tensor) else type(out).__name__
        raise AggregationError(
            f"reduce: the callable {reducer_name(fn)} must return a tensor of shape {expected}, got {got}"
        )
    return out


def combine(tensors: Sequence[Tensor], reduce: ReducerLike) -> Tensor:
    """Elementwise combination of equally shaped tensors ``[rows, F]`` (hetero ``type_combine``).

    A built-in name reduces the stack ``[T, rows, F]`` over ``T``; a user callable gets it as a
    segment reduction (row ``i`` of every tensor is segment ``i``), so one reducer works everywhere.
    """
    check_reducer(reduce, "type_combine")
    stacked = torch.stack(list(tensors), dim=0)
    if isinstance(reduce, str):
        return _REDUCER_TABLE[reduce].combine(stacked)
    rows = stacked.shape[1]
    index = torch.arange(rows, device=stacked.device).repeat(stacked.shape[0])
    return _user_aggregate(reduce, stacked.reshape((-1,) + tuple(stacked.shape[2:])), index, rows)


def aggregate_repeated(values: Tensor, times: int, reduce: str) -> Tensor:
    """:func:`aggregate` for the index ``arange(S).repeat_interleave(times)``, without a scatter.

    ``values [S * times, F...]`` is viewed as ``[S, times, F...]`` and reduced over ``times`` with
    the built-in ``reduce`` (the regular-layout fast path, see :mod:`graphblocks.layout`); its
    backward is a broadcast instead of a gather. Returns ``[S, F...]``; equals the generic path up
    to float rounding (max/min ties share the gradient evenly, as there).
    """
    if not isinstance(reduce, str):
        raise AggregationError(f"reduce: aggregate_repeated takes a built-in name {list(REDUCERS)}, got {reduce!r}")
    check_reducer(reduce, "reduce")
    if times < 1 or values.shape[0] % times:
        raise AggregationError(
            f"times: expected a positive divisor of the {values.shape[0]} rows of values, got {times}"
        )
    grouped = values.reshape((values.shape[0] // times, times) + tuple(values.shape[1:])).transpose(0, 1)
    if reduce == "mean":
        # The sum divided by the count, as the generic path; a mean over the transposed view would
        # also materialize its gradient in the transposed layout and copy it back.
        return _REDUCER_TABLE["sum"].combine(grouped) / times
    return _REDUCER_TABLE[reduce].combine(grouped)
