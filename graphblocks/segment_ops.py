"""Per-segment softmax, variance and normalization (jraph's ``segment_*``, PyG's ``utils.softmax``).

Every function takes ``values [R, ...]`` (rows, any trailing dims such as attention heads), the
``index [R]`` int64 segment id of each row in ``[0, num_segments)`` (need not be sorted) and
``num_segments``; it works row-block by row-block: the rows ``r`` with ``index[r] == s`` form
segment ``s``, and the trailing dims are independent columns.

- ``segment_softmax(logits, index, S) -> [R, ...]``: ``exp(x_r) / sum_{q in seg(r)} exp(x_q)``.
- ``segment_variance(values, index, S) -> [S, ...]``: population variance of each segment.
- ``segment_std(values, index, S) -> [S, ...]``: its square root.
- ``segment_normalize(values, index, S, eps) -> [R, ...]``: ``(x - mean) / sqrt(var + eps)``.

Empty segments are fine everywhere: they give 0 in the ``[S, ...]`` results and own no rows of
the ``[R, ...]`` ones. Bad arguments raise a one-line ``TypeError`` or
:class:`~graphblocks.AggregationError` naming the argument. On CPU the index range is checked too;
on other devices that would cost a host sync per call, so there an out-of-range index is the
device's own error (check graphs once with ``graph.validate()``).
"""

from __future__ import annotations

import math
import operator
from typing import Any

import torch
from torch import Tensor

from .aggregation import AggregationError, aggregate, segment_counts
from .graphs import is_tracing

__all__ = ["segment_normalize", "segment_softmax", "segment_std", "segment_variance"]


def _check_num_segments(num_segments: Any) -> int:
    if isinstance(num_segments, bool):
        raise TypeError(f"num_segments: expected an int, got {num_segments!r}")
    try:
        count = operator.index(num_segments)
    except TypeError:
        raise TypeError(f"num_segments: expected an int, got {type(num_segments).__name__} {num_segments!r}") from None
    if count < 0:
        raise AggregationError(f"num_segments: expected >= 0, got {count}")
    return count


def _check_arguments(name: str, values: Any, index: Any, num_segments: Any) -> int:
    """Validate ``values [R, ...]``, ``index [R]`` and ``num_segments``; returns ``num_segments``."""
    if not isinstance(values, Tensor):
        raise TypeError(f"{name}: expected a tensor [rows, ...], got {type(values).__name__}")
    if values.dim() == 0:
        raise AggregationError(f"{name}: expected a tensor with a row dimension [rows, ...], got a 0-d tensor")
    if not values.is_floating_point():
        raise TypeError(f"{name}: expected a floating point dtype, got {values.dtype}")
    if not isinstance(index, Tensor):
        raise TypeError(f"index: expected a 1-d int64 tensor, got {type(index).__name__}")
    if index.dtype != torch.int64:
        raise TypeError(f"index: expected dtype torch.int64, got {index.dtype}")
    if index.dim() != 1 or index.shape[0] != values.shape[0]:
        raise AggregationError(
            f"index: expected shape [{values.shape[0]}] (one segment id per row of {name}), got {tuple(index.shape)}"
        )
    count = _check_num_segments(num_segments)
    # The range check costs a host sync: on CPU only, and never while torch.compile/export traces.
    if index.device.type == "cpu" and index.numel() and not is_tracing(index):
        lo, hi = int(index.min()), int(index.max())
        if lo < 0 or hi >= count:
            raise AggregationError(
                f"index: expected segment ids in [0, {count}) (num_segments), got range [{lo}, {hi}]"
            )
    return count


def _as_columns(values: Tensor) -> Tensor:
    """``[R, ...] -> [R, C]``: the trailing dims as independent columns (``[R] -> [R, 1]``)."""
    return values.reshape(values.shape[0], math.prod(values.shape[1:]))


def _segment_mean_and_variance(values: Tensor, index: Tensor, num_segments: int) -> tuple[Tensor, Tensor]:
    """``([S, C], [S, C])`` per-segment mean and population variance of ``values [R, C]`` (empty: 0, 0).

    Two passes (mean first, then the mean squared deviation), not ``E[x^2] - E[x]^2``, which
    cancels catastrophically when the mean is large against the spread.
    """
    counts = segment_counts(index, num_segments, values.dtype).clamp(min=1).unsqueeze(-1)
    mean = aggregate(values, index, num_segments, "sum") / counts
    deviation = values - mean.index_select(0, index)
    variance = aggregate(deviation * deviation, index, num_segments, "sum") / counts
    return mean, variance


def segment_softmax(logits: Tensor, index: Tensor, num_segments: int) -> Tensor:
    """``[R, ...]``: the softmax of the rows of each segment, per trailing column (e.g. per head).

    ``out[r] = exp(logits[r]) / sum_{q: index[q] == index[r]} exp(logits[q])``, so the rows of
    every non-empty segment sum to 1 (as ``torch.softmax`` over that segment's rows).

    Numerically stable: each segment's max is subtracted first. The max is detached: softmax does
    not change under a per-segment shift, so the shift carries no gradient, and the gradient is
    exactly softmax's Jacobian (checked with ``torch.autograd.gradcheck``).

    ``-inf`` logits get weight 0 (a masked edge). A segment whose logits are all ``-inf`` gives
    0 in every row, not NaN (``torch.softmax`` gives NaN there): an attention layer then reads 0
    for a node whose every in-edge is masked, as for a node without in-edges. ``+inf`` or NaN
    logits give NaN in their segment, as in ``torch.softmax``.

    Args:
        logits: ``[R, ...]`` floating tensor, for example edge logits ``[E, H]`` with ``H`` heads.
        index: ``[R]`` int64 segment id of each row, in ``[0, num_segments)``, e.g. ``receivers``.
        num_segments: number of segments, e.g. the number of nodes (segments may be empty).

    Returns:
        ``[R, ...]`` weights of ``logits.dtype``, in ``[0, 1]``.
    """
    num_segments = _check_arguments("logits", logits, index, num_segments)
    columns = _as_columns(logits)
    maxes = aggregate(columns.detach(), index, num_segments, "max")
    # An all -inf segment has max -inf, and -inf - -inf is NaN: shift such segments by 0 instead.
    maxes = torch.where(torch.isneginf(maxes), torch.zeros_like(maxes), maxes)
    exp = torch.exp(columns - maxes.index_select(0, index))
    totals = aggregate(exp, index, num_segments, "sum")
    # A finite max makes one term exp(0) = 1, so totals >= 1 unless every logit is -inf (total 0).
    totals = torch.where(totals == 0, torch.ones_like(totals), totals)
    return (exp / totals.index_select(0, index)).reshape(logits.shape)


def segment_variance(values: Tensor, index: Tensor, num_segments: int) -> Tensor:
    """``[num_segments, ...]``: the population variance of each segment's rows (0 for empty segments).

    ``var_s = mean_{r in s} (x_r - mean_s)^2`` (divides by the number of rows, not rows - 1, as
    jraph's ``segment_variance``); a segment of one row has variance 0.

    Args:
        values: ``[R, ...]`` floating tensor.
        index: ``[R]`` int64 segment id of each row, in ``[0, num_segments)``.
        num_segments: number of output rows.
    """
    num_segments = _check_arguments("values", values, index, num_segments)
    _, variance = _segment_mean_and_variance(_as_columns(values), index, num_segments)
    return variance.reshape((num_segments,) + tuple(values.shape[1:]))


def segment_std(values: Tensor, index: Tensor, num_segments: int) -> Tensor:
    """``[num_segments, ...]``: the population standard deviation of each segment (0 for empty ones).

    ``sqrt(segment_variance(...))``. Where the variance is 0 (one row, equal rows, an empty
    segment) the gradient is taken as 0 instead of the infinite derivative of ``sqrt`` at 0, so
    gradients stay finite.
    """
    variance = segment_variance(values, index, num_segments)
    positive = variance > 0
    # sqrt of a clamped copy, so the branch torch.where discards has a finite gradient too.
    safe = torch.sqrt(torch.where(positive, variance, torch.ones_like(variance)))
    return torch.where(positive, safe, torch.zeros_like(variance))


def segment_normalize(values: Tensor, index: Tensor, num_segments: int, eps: float = 1e-5) -> Tensor:
    """``[R, ...]``: the rows of each segment shifted to mean 0 and scaled to variance ~1.

    ``out[r] = (x_r - mean_s) / sqrt(var_s + eps)`` with ``s = index[r]`` and the population
    variance (jraph's ``segment_normalize``; per graph, a graph-wise layer norm without affine
    weights). A segment of one row, or of equal rows, gives 0.

    Args:
        values: ``[R, ...]`` floating tensor.
        index: ``[R]`` int64 segment id of each row, in ``[0, num_segments)``.
        num_segments: number of segments.
        eps: ``> 0``, added to the variance so constant segments do not divide by 0.
    """
    num_segments = _check_arguments("values", values, index, num_segments)
    if isinstance(eps, bool) or not isinstance(eps, (int, float)) or not math.isfinite(eps) or eps <= 0:
        raise AggregationError(f"eps: expected a finite number > 0, got {eps!r}")
    columns = _as_columns(values)
    mean, variance = _segment_mean_and_variance(columns, index, num_segments)
    scale = torch.rsqrt(variance + eps)
    normalized = (columns - mean.index_select(0, index)) * scale.index_select(0, index)
    return normalized.reshape(values.shape)
