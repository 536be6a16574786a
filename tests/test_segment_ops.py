"""segment_softmax, segment_variance, segment_std and segment_normalize against per-segment loops."""

from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import graphblocks as gb

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NEG_INF = float("-inf")


# ----------------------------------------------------------------------------- inputs


@st.composite
def segmented(draw, dtype=torch.float64, masked=False):
    """``(values [R, ...], index [R], num_segments)`` with empty segments, repeated ids, trailing dims."""
    num_segments = draw(st.integers(0, 5))
    rows = draw(st.integers(0, 10)) if num_segments else 0
    index = draw(st.lists(st.integers(0, max(num_segments - 1, 0)), min_size=rows, max_size=rows))
    trailing = draw(st.sampled_from([(), (1,), (3,), (2, 3)]))
    gen = torch.Generator().manual_seed(draw(st.integers(0, 2**31 - 1)))
    values = 3 * torch.randn((rows,) + trailing, generator=gen, dtype=dtype)
    if masked:  # -inf logits, sometimes filling a whole segment
        mask = torch.rand(values.shape, generator=gen) < draw(st.sampled_from([0.0, 0.3, 1.0]))
        values = values.masked_fill(mask, NEG_INF)
    return values, torch.tensor(index, dtype=torch.int64), num_segments


def rows_of(index, s):
    return (index == s).nonzero().flatten()


# ----------------------------------------------------------------------------- references (plain loops)


def reference_softmax(logits, index, num_segments):
    out = torch.zeros_like(logits)
    for s in range(num_segments):
        rows = rows_of(index, s)
        if len(rows):
            seg = logits[rows]
            all_masked = torch.isneginf(seg).all(0, keepdim=True)
            out[rows] = torch.where(all_masked, torch.zeros_like(seg), torch.softmax(seg, dim=0))
    return out


def reference_variance(values, index, num_segments):
    out = values.new_zeros((num_segments,) + tuple(values.shape[1:]))
    for s in range(num_segments):
        rows = rows_of(index, s)
        if len(rows):
            out[s] = torch.var(values[rows], dim=0, correction=0)
    return out


def reference_normalize(values, index, num_segments, eps):
    out = torch.zeros_like(values)
    for s in range(num_segments):
        rows = rows_of(index, s)
        if len(rows):
            seg = values[rows]
            out[rows] = (seg - seg.mean(0)) / torch.sqrt(torch.var(seg, dim=0, correction=0) + eps)
    return out


# ----------------------------------------------------------------------------- segment_softmax


@SETTINGS
@given(segmented(masked=True))
def test_softmax_matches_torch_softmax_per_segment(case):
    logits, index, num_segments = case
    out = gb.segment_softmax(logits, index, num_segments)
    assert out.shape == logits.shape and out.dtype == logits.dtype
    assert not torch.isnan(out).any()
    torch.testing.assert_close(out, reference_softmax(logits, index, num_segments), rtol=1e-12, atol=1e-12)


@SETTINGS
@given(segmented())
def test_softmax_weights_sum_to_one_in_every_nonempty_segment(case):
    logits, index, num_segments = case
    totals = gb.aggregate(gb.segment_softmax(logits, index, num_segments), index, num_segments, "sum")
    counts = torch.bincount(index, minlength=num_segments)
    expected = (counts > 0).to(logits.dtype).view((-1,) + (1,) * (logits.dim() - 1)).expand_as(totals)
    torch.testing.assert_close(totals, expected, rtol=0, atol=1e-12)


def test_softmax_is_stable_for_huge_logits():
    # exp(1e4) overflows float32 (and float64): only the max shift keeps this finite.
    logits = torch.tensor([[1e4, -1e4], [1e4 - 1, -1e4 + 2], [-5e3, 5e3]], dtype=torch.float32)
    index = torch.tensor([0, 0, 1])
    out = gb.segment_softmax(logits, index, 2)
    expected = torch.cat([torch.softmax(logits[:2].double(), 0), torch.ones(1, 2, dtype=torch.float64)])
    torch.testing.assert_close(out.double(), expected, rtol=1e-6, atol=1e-7)


def test_softmax_of_an_all_minus_inf_segment_is_zero_with_finite_gradients():
    logits = torch.tensor([[NEG_INF, 0.5], [NEG_INF, 1.0], [2.0, NEG_INF], [NEG_INF, NEG_INF]], requires_grad=True)
    index = torch.tensor([0, 0, 1, 2])
    out = gb.segment_softmax(logits, index, 4)  # segment 3 is empty
    # column 0 of segment 0 and both columns of segment 2 are all -inf: 0, not NaN
    assert out[:2, 0].tolist() == [0.0, 0.0] and out[3].tolist() == [0.0, 0.0]
    torch.testing.assert_close(out[:2, 1], torch.softmax(torch.tensor([0.5, 1.0]), 0))
    assert out[2].tolist() == [1.0, 0.0]
    (out * torch.randn(out.shape, generator=torch.Generator().manual_seed(0))).sum().backward()
    assert torch.isfinite(logits.grad).all()
    assert logits.grad[[0, 1, 3], 0].abs().sum() == 0 and logits.grad[3].abs().sum() == 0


def test_softmax_with_plus_inf_or_nan_logits_is_nan_as_torch_softmax():
    logits = torch.tensor([float("inf"), 1.0, float("nan"), 2.0, 3.0])
    index = torch.tensor([0, 0, 1, 1, 2])
    out = gb.segment_softmax(logits, index, 3)
    assert torch.isnan(out[:4]).all()
    assert out[4] == 1.0  # other segments are unaffected


@settings(max_examples=10, deadline=None)
@given(segmented(masked=True))
def test_softmax_gradcheck(case):
    logits, index, num_segments = case
    logits = logits.masked_fill(torch.isneginf(logits), -50.0).requires_grad_()  # finite: gradcheck perturbs
    assert torch.autograd.gradcheck(lambda x: gb.segment_softmax(x, index, num_segments), (logits,))


def test_softmax_gradient_matches_torch_softmax_per_segment():
    gen = torch.Generator().manual_seed(3)
    index = torch.tensor([2, 0, 2, 2, 0, 4, 2])  # segments 1 and 3 empty
    logits = torch.randn(7, 2, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    upstream = torch.randn(7, 2, 3, generator=gen, dtype=torch.float64)
    (grad,) = torch.autograd.grad((gb.segment_softmax(logits, index, 5) * upstream).sum(), logits)
    (expected,) = torch.autograd.grad((reference_softmax(logits, index, 5) * upstream).sum(), logits)
    torch.testing.assert_close(grad, expected, rtol=1e-12, atol=1e-12)
    assert grad.abs().sum() > 0


def test_softmax_on_no_rows_and_one_dimensional_logits():
    empty = gb.segment_softmax(torch.zeros(0, 4, 0), torch.zeros(0, dtype=torch.int64), 3)
    assert empty.shape == (0, 4, 0)
    logits = torch.tensor([1.0, 2.0, 3.0])
    out = gb.segment_softmax(logits, torch.tensor([1, 0, 1]), 2)
    torch.testing.assert_close(
        out,
        torch.stack(
            [
                torch.softmax(torch.tensor([1.0, 3.0]), 0)[0],
                torch.tensor(1.0),
                torch.softmax(torch.tensor([1.0, 3.0]), 0)[1],
            ]
        ),
    )


# ----------------------------------------------------------------------------- variance, std, normalize


@SETTINGS
@given(segmented())
def test_variance_matches_population_variance_per_segment(case):
    values, index, num_segments = case
    out = gb.segment_variance(values, index, num_segments)
    assert out.shape == (num_segments,) + tuple(values.shape[1:])
    torch.testing.assert_close(out, reference_variance(values, index, num_segments), rtol=1e-10, atol=1e-12)


@SETTINGS
@given(segmented())
def test_std_is_the_square_root_of_the_variance(case):
    values, index, num_segments = case
    torch.testing.assert_close(
        gb.segment_std(values, index, num_segments),
        reference_variance(values, index, num_segments).sqrt(),
        rtol=1e-10,
        atol=1e-12,
    )


@SETTINGS
@given(segmented(), st.sampled_from([1e-5, 1e-2, 1.0]))
def test_normalize_matches_the_per_segment_formula(case, eps):
    values, index, num_segments = case
    out = gb.segment_normalize(values, index, num_segments, eps=eps)
    assert out.shape == values.shape
    torch.testing.assert_close(out, reference_normalize(values, index, num_segments, eps), rtol=1e-10, atol=1e-12)


def test_variance_stays_accurate_for_a_large_mean():
    # mean 1e4, spread 1: E[x^2] - E[x]^2 loses every digit in float32; two passes do not.
    gen = torch.Generator().manual_seed(0)
    values = 1e4 + torch.randn(200, 2, generator=gen, dtype=torch.float64)
    index = torch.arange(200) % 3
    out = gb.segment_variance(values.float(), index, 3)
    torch.testing.assert_close(out.double(), reference_variance(values, index, 3), rtol=1e-3, atol=0)


def test_normalize_gives_zero_mean_and_unit_variance():
    gen = torch.Generator().manual_seed(1)
    values = 5 + 4 * torch.randn(40, 3, generator=gen, dtype=torch.float64)
    index = torch.randint(0, 4, (40,), generator=gen)
    out = gb.segment_normalize(values, index, 5, eps=1e-12)  # segment 4 is empty
    torch.testing.assert_close(
        gb.aggregate(out, index, 5, "mean"), torch.zeros(5, 3, dtype=torch.float64), rtol=0, atol=1e-12
    )
    expected = (torch.bincount(index, minlength=5) > 0).double().unsqueeze(-1).expand(5, 3)
    torch.testing.assert_close(gb.segment_variance(out, index, 5), expected, rtol=1e-9, atol=1e-12)


def test_single_row_and_constant_segments():
    values = torch.tensor([[2.0, -1.0], [3.0, 3.0], [3.0, 3.0]])
    index = torch.tensor([0, 1, 1])
    assert gb.segment_variance(values, index, 3).abs().sum() == 0
    assert gb.segment_normalize(values, index, 3).abs().sum() == 0


def test_std_gradient_is_finite_at_zero_variance():
    values = torch.tensor([[2.0], [3.0], [3.0], [1.0], [4.0]], dtype=torch.float64, requires_grad=True)
    index = torch.tensor([0, 1, 1, 2, 2])
    gb.segment_std(values, index, 4).sum().backward()
    assert torch.isfinite(values.grad).all()
    assert values.grad[:3].abs().sum() == 0  # zero variance: gradient 0
    torch.testing.assert_close(values.grad[3:], torch.tensor([[-0.5], [0.5]], dtype=torch.float64))


@settings(max_examples=10, deadline=None)
@given(segmented())
def test_variance_std_normalize_gradcheck(case):
    values, index, num_segments = case
    values = values.requires_grad_()
    assert torch.autograd.gradcheck(lambda x: gb.segment_variance(x, index, num_segments), (values,))
    assert torch.autograd.gradcheck(lambda x: gb.segment_normalize(x, index, num_segments, eps=1e-3), (values,))
    # std: only where every segment has a positive variance (sqrt is not differentiable at 0)
    if bool((gb.segment_variance(values, index, num_segments) > 1e-6).all()):
        assert torch.autograd.gradcheck(lambda x: gb.segment_std(x, index, num_segments), (values,))


# ----------------------------------------------------------------------------- argument errors

OPS = {
    "segment_softmax": (gb.segment_softmax, "logits"),
    "segment_variance": (gb.segment_variance, "values"),
    "segment_std": (gb.segment_std, "values"),
    "segment_normalize": (gb.segment_normalize, "values"),
}
GOOD = (torch.randn(4, 2), torch.tensor([0, 1, 1, 0]), 2)


@pytest.mark.parametrize("op", sorted(OPS))
@pytest.mark.parametrize(
    "bad, error, starts",
    [
        ({0: [[1.0, 2.0]] * 4}, TypeError, "{values}: expected a tensor"),
        ({0: torch.ones(4, 2, dtype=torch.int64)}, TypeError, "{values}: expected a floating point dtype"),
        ({0: torch.tensor(1.0)}, gb.AggregationError, "{values}: expected a tensor with a row dimension"),
        ({1: [0, 1, 1, 0]}, TypeError, "index: expected a 1-d int64 tensor"),
        ({1: torch.tensor([0, 1, 1, 0], dtype=torch.int32)}, TypeError, "index: expected dtype torch.int64"),
        ({1: torch.tensor([0, 1, 1])}, gb.AggregationError, "index: expected shape [4]"),
        ({1: torch.tensor([[0, 1, 1, 0]])}, gb.AggregationError, "index: expected shape [4]"),
        ({1: torch.tensor([0, 1, 2, 0])}, gb.AggregationError, "index: expected segment ids in [0, 2)"),
        ({1: torch.tensor([0, -1, 1, 0])}, gb.AggregationError, "index: expected segment ids in [0, 2)"),
        ({2: -1}, gb.AggregationError, "num_segments: expected >= 0"),
        ({2: 2.0}, TypeError, "num_segments: expected an int"),
        ({2: True}, TypeError, "num_segments: expected an int"),
    ],
)
def test_bad_arguments_name_the_argument(op, bad, error, starts):
    fn, values_name = OPS[op]
    args = list(GOOD)
    for position, value in bad.items():
        args[position] = value
    with pytest.raises(error) as info:
        fn(*args)
    message = str(info.value)
    assert message.startswith(starts.format(values=values_name)), message
    assert "\n" not in message


@pytest.mark.parametrize("eps", [0.0, -1e-5, float("nan"), float("inf"), True, "1e-5"])
def test_normalize_rejects_a_bad_eps(eps):
    with pytest.raises(gb.AggregationError, match=r"^eps: expected a finite number > 0"):
        gb.segment_normalize(*GOOD, eps=eps)


def test_num_segments_accepts_integer_likes():
    import numpy as np

    out = gb.segment_softmax(GOOD[0], GOOD[1], np.int64(3))
    assert out.shape == (4, 2)
