"""Segment aggregation: reducers, empty segments, gradients, backends."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import graphblocks as gb
from graphblocks import aggregation
from graphblocks.testing import corner_case_batch

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
REDUCERS = gb.REDUCERS


def reference(values: torch.Tensor, index: torch.Tensor, num_segments: int, reduce: str) -> torch.Tensor:
    """Brute force: reduce the rows of each segment in Python; 0 for an empty segment."""
    rows = []
    for s in range(num_segments):
        members = [values[r] for r in range(values.shape[0]) if int(index[r]) == s]
        if not members:
            rows.append(torch.zeros(values.shape[1:], dtype=values.dtype))
            continue
        stacked = torch.stack(members)
        rows.append(
            {
                "sum": stacked.sum(0),
                "mean": stacked.mean(0),
                "max": stacked.max(0).values,
                "min": stacked.min(0).values,
            }[reduce]
        )
    return torch.stack(rows) if rows else values.new_zeros((0,) + tuple(values.shape[1:]))


@st.composite
def segment_problems(draw, dtype=torch.float64):
    num_segments = draw(st.integers(0, 6))
    rows = draw(st.integers(0, 12)) if num_segments else 0
    index = draw(st.lists(st.integers(0, max(num_segments - 1, 0)), min_size=rows, max_size=rows))
    width = draw(st.integers(1, 3))
    values = draw(st.lists(st.floats(-10, 10, allow_nan=False, width=32), min_size=rows * width, max_size=rows * width))
    return (
        torch.tensor(values, dtype=dtype).reshape(rows, width),
        torch.tensor(index, dtype=torch.int64),
        num_segments,
    )


@pytest.mark.parametrize("reduce", REDUCERS)
@SETTINGS
@given(problem=segment_problems())
def test_matches_brute_force(reduce, problem):
    values, index, num_segments = problem
    out = gb.aggregate(values, index, num_segments, reduce)
    assert out.shape == (num_segments, values.shape[1]) and out.dtype == values.dtype
    torch.testing.assert_close(out, reference(values, index, num_segments, reduce))
    counts = gb.segment_counts(index, num_segments, values.dtype)
    torch.testing.assert_close(gb.aggregate(values, index, num_segments, reduce, counts=counts), out)


@pytest.mark.parametrize("reduce", REDUCERS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_empty_segments_give_zero(reduce, dtype):
    values = torch.tensor([[-3.0, 4.0], [-1.0, 2.0], [5.0, -6.0]], dtype=dtype)
    index = torch.tensor([1, 1, 3])
    out = gb.aggregate(values, index, 5, reduce)
    for s in (0, 2, 4):
        assert torch.equal(out[s], torch.zeros(2, dtype=dtype)), (reduce, s)
    assert torch.isfinite(out).all()
    expected_1 = {"sum": [-4.0, 6.0], "mean": [-2.0, 3.0], "max": [-1.0, 4.0], "min": [-3.0, 2.0]}[reduce]
    assert out[1].tolist() == expected_1  # an all-negative column keeps its max (no 0 leaks in)
    # no rows at all
    empty = gb.aggregate(torch.zeros(0, 2, dtype=dtype), torch.zeros(0, dtype=torch.int64), 3, reduce)
    assert torch.equal(empty, torch.zeros(3, 2, dtype=dtype))


@pytest.mark.parametrize("reduce", REDUCERS)
def test_multidimensional_values(reduce):
    values = torch.randn(6, 2, 3, dtype=torch.float64)
    index = torch.tensor([0, 2, 2, 0, 3, 2])
    out = gb.aggregate(values, index, 5, reduce)
    assert out.shape == (5, 2, 3)
    torch.testing.assert_close(out, reference(values, index, 5, reduce))


@pytest.mark.parametrize("reduce", REDUCERS)
def test_gradcheck(reduce):
    torch.manual_seed(0)
    values = torch.randn(9, 3, dtype=torch.float64, requires_grad=True)  # distinct values: no ties
    index = torch.tensor([0, 0, 2, 2, 2, 4, 0, 5, 5])  # segments 1 and 3 empty
    assert torch.autograd.gradcheck(lambda v: gb.aggregate(v, index, 6, reduce), (values,))


def test_max_min_gradient_goes_to_the_extreme_rows_and_splits_ties():
    values = torch.tensor([[1.0], [3.0], [3.0], [2.0]], requires_grad=True)
    index = torch.tensor([0, 0, 0, 1])
    gb.aggregate(values, index, 3, "max").sum().backward()
    assert values.grad.flatten().tolist() == [0.0, 0.5, 0.5, 1.0]
    values.grad = None
    gb.aggregate(values, index, 3, "min").sum().backward()
    assert values.grad.flatten().tolist() == [1.0, 0.0, 0.0, 1.0]


def test_argument_errors():
    v, i = torch.randn(3, 2), torch.tensor([0, 1, 1])
    with pytest.raises(gb.AggregationError, match="reduce: expected one of"):
        gb.aggregate(v, i, 2, "median")
    with pytest.raises(gb.AggregationError, match=r"index: expected shape \[3\]"):
        gb.aggregate(v, i[:2], 2)
    with pytest.raises(gb.AggregationError, match=r"index: expected shape \[3\]"):
        gb.aggregate(v, i.reshape(3, 1), 2)
    with pytest.raises(gb.AggregationError, match="index: expected dtype torch.int64"):
        gb.aggregate(v, i.int(), 2)
    with pytest.raises(gb.AggregationError, match="backend: expected one of"):
        gb.aggregate(v, i, 2, backend="cuda-magic")
    assert issubclass(gb.AggregationError, ValueError)


# ----------------------------------------------------------------------------- backend selection


def test_backend_context_manager_restores():
    assert gb.get_aggregation_backend() == "torch"
    with pytest.raises(gb.AggregationError, match="backend"), gb.aggregation_backend("nope"):
        pass
    assert gb.get_aggregation_backend() == "torch"
    if gb.scatter_available():
        with gb.aggregation_backend("scatter"):
            assert gb.get_aggregation_backend() == "scatter"
            with gb.aggregation_backend("torch"):
                assert gb.get_aggregation_backend() == "torch"
            assert gb.get_aggregation_backend() == "scatter"
        with pytest.raises(RuntimeError), gb.aggregation_backend("scatter"):
            raise RuntimeError("inside")
        assert gb.get_aggregation_backend() == "torch"


def test_set_backend():
    previous = gb.get_aggregation_backend()
    try:
        gb.set_aggregation_backend("torch")
        assert gb.get_aggregation_backend() == "torch"
        with pytest.raises(gb.AggregationError, match="backend"):
            gb.set_aggregation_backend("bogus")
        assert gb.get_aggregation_backend() == "torch"
    finally:
        gb.set_aggregation_backend(previous)


@pytest.mark.skipif(aggregation.scatter_available(), reason="torch_scatter is installed")
def test_scatter_backend_missing_is_a_clear_error():
    with pytest.raises(gb.AggregationError, match="torch_scatter"):
        gb.set_aggregation_backend("scatter")
    with pytest.raises(gb.AggregationError, match="torch_scatter"):
        gb.aggregate(torch.ones(1, 1), torch.zeros(1, dtype=torch.int64), 1, backend="scatter")


def _import_with_env(value: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "GRAPHBLOCKS_AGGREGATION_BACKEND": value}
    code = "import graphblocks as gb; print(gb.get_aggregation_backend())"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)


def test_environment_variable():
    if gb.scatter_available():
        result = _import_with_env("scatter")
        assert result.returncode == 0, result.stderr
        assert result.stdout.strip() == "scatter"
    else:
        result = _import_with_env("bogus")
        assert result.returncode != 0
        assert "AggregationError" in result.stderr and "backend: expected one of" in result.stderr


# ----------------------------------------------------------------------------- the scatter backend


@pytest.mark.parametrize("reduce", REDUCERS)
def test_scatter_backend_matches_torch(reduce):
    pytest.importorskip("torch_scatter")
    torch.manual_seed(0)
    values = torch.randn(40, 3, dtype=torch.float64)
    index = torch.randint(0, 12, (40,))
    index[index == 5] = 6  # an empty segment
    v1, v2 = values.clone().requires_grad_(True), values.clone().requires_grad_(True)
    a = gb.aggregate(v1, index, 14, reduce, backend="torch")
    b = gb.aggregate(v2, index, 14, reduce, backend="scatter")
    torch.testing.assert_close(b, a)
    assert torch.equal(b[5], torch.zeros(3, dtype=torch.float64)) and torch.equal(
        b[13], torch.zeros(3, dtype=torch.float64)
    )
    weights = torch.randn(14, 3, dtype=torch.float64)
    (a * weights).sum().backward()
    (b * weights).sum().backward()
    torch.testing.assert_close(v2.grad, v1.grad)  # no ties (random values): same gradients


@pytest.mark.parametrize("reduce", REDUCERS)
def test_scatter_backend_through_blocks(reduce):
    pytest.importorskip("torch_scatter")
    graph = corner_case_batch(dtype=torch.float64)
    torch.manual_seed(0)
    net = gb.GraphNetwork(gb.MLP([4], 3), gb.MLP([4], 3), gb.MLP([4], 2), reducer=reduce, use_globals=True).double()
    expected = net(graph)
    with gb.aggregation_backend("scatter"):
        out = net(graph)
    from graphblocks.testing import assert_graphs_close

    assert_graphs_close(out, expected)


# ----------------------------------------------------------------------------- the reducer table


def _sum_by_loop(values, index, num_segments):
    out = values.new_zeros((num_segments,) + tuple(values.shape[1:]))
    for row, segment in enumerate(index.tolist()):
        out[segment] = out[segment] + values[row]
    return out


@pytest.mark.parametrize("name", ["median", "Mean", "", "concat"])
def test_unknown_reducer_names_are_rejected_everywhere(name):
    # Regression: unknown names used to fall through to `min` in some paths.
    values, index = torch.randn(5, 2), torch.tensor([0, 0, 1, 2, 2])
    with pytest.raises(gb.AggregationError, match="reduce: expected one of"):
        gb.aggregate(values, index, 3, name)
    with pytest.raises(ValueError, match="reducer: expected one of"):
        gb.NodeBlock(lambda x: x, reducer=name)
    with pytest.raises(ValueError, match="reducer: expected one of"):
        gb.GraphNetwork(lambda x: x, lambda x: x, reducer=name)
    # A reducer changed after construction fails at the call instead of computing something else.
    block = gb.NodeBlock(lambda x: x, use_globals=False, reducer="max")
    block.reducer = name
    with pytest.raises(ValueError, match="expected one of"):
        block(corner_case_batch())


def test_user_callable_reducer_equals_the_builtin_it_reimplements():
    graph = corner_case_batch()
    model = gb.MLP([4], 3, in_size=graph.nodes.shape[1] + graph.edges.shape[1])
    builtin = gb.NodeBlock(model, use_globals=False, reducer="sum")(graph)
    custom = gb.NodeBlock(model, use_globals=False, reducer=_sum_by_loop)(graph)
    torch.testing.assert_close(custom.nodes, builtin.nodes)
    values, index = torch.randn(6, 2), torch.tensor([1, 1, 3, 0, 3, 3])
    torch.testing.assert_close(gb.aggregate(values, index, 5, _sum_by_loop), gb.aggregate(values, index, 5, "sum"))


def test_user_reducer_with_a_wrong_output_shape_is_named():
    def first_row(values, index, num_segments):
        return values[:1]

    with pytest.raises(gb.AggregationError, match="callable first_row must return a tensor of shape"):
        gb.aggregate(torch.randn(4, 2), torch.tensor([0, 1, 1, 2]), 3, first_row)
