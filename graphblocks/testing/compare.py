"""Comparison of graph containers with readable failure messages.

:func:`assert_graphs_close` and :func:`assert_graphs_equal` compare two
:class:`~graphblocks.GraphsTuple` (or two :class:`~graphblocks.HeteroGraphsTuple`) field by
field: index fields (``senders``, ``receivers``, ``n_node``, ``n_edge``) exactly, feature fields
(``nodes``, ``edges``, ``globals``) within ``atol + rtol * |expected|`` (or exactly). On a
mismatch they raise one ``AssertionError`` that lists every differing field, for example::

    graphs differ:
      nodes: 2 of 12 elements differ (atol=1e-05, rtol=0.0001); max abs difference 0.5 at [3, 1]
        (row 3 is in graph 1): actual 1.5, expected 1.0
      globals: actual is None, expected a tensor of shape (2, 4)

:func:`tensor_mismatch` is the building block: the message for one pair of tensors, or ``None``.
"""

from __future__ import annotations

import functools
from typing import Optional

import torch
from torch import Tensor

from ..graphs import AnyGraph, GraphsTuple, HeteroGraphsTuple

__all__ = ["assert_graphs_close", "assert_graphs_equal", "default_tolerances", "tensor_mismatch"]


_TOLERANCES = {
    torch.float16: (1e-3, 1e-3),
    torch.bfloat16: (1e-2, 1e-2),
    torch.float32: (1e-5, 1e-4),
    torch.float64: (1e-10, 1e-7),
}


def default_tolerances(dtype: torch.dtype) -> tuple[float, float]:
    """``(atol, rtol)`` used when none are given: ``(1e-5, 1e-4)`` for float32,
    ``(1e-10, 1e-7)`` for float64, ``(1e-3, 1e-3)`` for float16, ``(1e-2, 1e-2)`` for bfloat16,
    ``(0, 0)`` for integer dtypes."""
    if not (dtype.is_floating_point or dtype.is_complex):
        return 0.0, 0.0
    return _TOLERANCES.get(dtype, (1e-5, 1e-4))


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _unravel(flat: int, shape: tuple[int, ...]) -> tuple[int, ...]:
    where = []
    for size in reversed(shape):
        flat, i = divmod(flat, size)
        where.append(i)
    return tuple(reversed(where))


def _describe(t: Optional[Tensor]) -> str:
    return "None" if t is None else f"a tensor of shape {tuple(t.shape)}"


def tensor_mismatch(
    name: str,
    actual: Optional[Tensor],
    expected: Optional[Tensor],
    *,
    atol: Optional[float] = None,
    rtol: Optional[float] = None,
    exact: bool = False,
    check_dtype: bool = True,
    row_graph: Optional[Tensor] = None,
) -> Optional[str]:
    """A one-paragraph description of how ``actual`` differs from ``expected``, or ``None``.

    Args:
        name: what is compared (``"nodes"``, ``"edges[a->to->b]"``...), the first word.
        actual, expected: tensors of the same shape, or ``None``.
        atol, rtol: elementwise tolerance ``|actual - expected| <= atol + rtol * |expected|``;
            ``None``: :func:`default_tolerances` of ``expected``'s dtype.
        exact: require equal values (NaN equals NaN at the same place; used for index fields).
        check_dtype: also require equal dtypes.
        row_graph: optional ``[rows]`` graph id of each row, to say which graph a bad row is in.
    """
    if actual is None and expected is None:
        return None
    if actual is None or expected is None:
        return f"{name}: actual is {_describe(actual)}, expected {_describe(expected)}"
    if not isinstance(actual, Tensor) or not isinstance(expected, Tensor):
        # Untyped callers pass arrays and lists too.
        return f"{name}: expected tensors, got {type(actual).__name__} and {type(expected).__name__}"  # type: ignore[unreachable]
    if tuple(actual.shape) != tuple(expected.shape):
        return f"{name}: actual has shape {tuple(actual.shape)}, expected shape {tuple(expected.shape)}"
    if check_dtype and actual.dtype != expected.dtype:
        return f"{name}: actual has dtype {actual.dtype}, expected dtype {expected.dtype}"
    if actual.numel() == 0:
        return None
    a, e = actual.detach(), expected.detach().to(actual.device)
    if a.dtype == e.dtype and torch.equal(a, e):  # fast path
        return None
    if not (a.is_floating_point() or a.is_complex()) and not (e.is_floating_point() or e.is_complex()):
        bad = a != e
        if not bool(bad.any()):
            return None
        first = tuple(bad.nonzero()[0].tolist())
        return (
            f"{name}: {int(bad.sum())} of {a.numel()} values differ; first at {list(first)}: "
            f"actual {a[first].item()}, expected {e[first].item()}"
        )
    work = torch.promote_types(a.dtype, e.dtype)
    if not work.is_floating_point and not work.is_complex:
        work = torch.float64
    a, e = a.to(work), e.to(work)
    if exact:
        atol_, rtol_ = 0.0, 0.0
    else:
        d_atol, d_rtol = default_tolerances(expected.dtype)
        atol_ = d_atol if atol is None else atol
        rtol_ = d_rtol if rtol is None else rtol
    if not exact and torch.allclose(a, e, rtol=rtol_, atol=atol_):  # fast path, same rule as below
        return None
    diff = (a - e).abs()
    both_nan = torch.isnan(a) & torch.isnan(e) if exact else torch.zeros_like(diff, dtype=torch.bool)
    ok = (a == e) | (diff <= atol_ + rtol_ * e.abs()) | both_nan
    bad = ~ok
    if not bool(bad.any()):
        return None
    # Locate the worst element (NaN differences count as infinitely bad).
    score = torch.where(torch.isnan(diff), torch.full_like(diff, float("inf")), diff)
    score = torch.where(bad, score, torch.full_like(score, -1.0))
    flat = int(torch.argmax(score.reshape(-1)))
    where = _unravel(flat, tuple(a.shape))
    tol = "exact" if exact else f"atol={atol_:g}, rtol={rtol_:g}"
    where_graph = ""
    if row_graph is not None and a.dim() >= 1 and row_graph.numel() == a.shape[0]:
        where_graph = f" (row {where[0]} is in graph {int(row_graph[where[0]])})"
    n_nan = int((torch.isnan(a) & ~torch.isnan(e)).sum())
    nan_note = f"; actual has {n_nan} NaN where expected has none" if n_nan else ""
    return (
        f"{name}: {int(bad.sum())} of {a.numel()} elements differ ({tol}); max abs difference "
        f"{_fmt(float(diff.reshape(-1)[flat]))} at {list(where)}{where_graph}: actual "
        f"{_fmt(float(a[where].real if a.is_complex() else a[where]))}, expected "
        f"{_fmt(float(e[where].real if e.is_complex() else e[where]))}{nan_note}"
    )


def graph_mismatches(
    actual: AnyGraph,
    expected: AnyGraph,
    *,
    atol: Optional[float] = None,
    rtol: Optional[float] = None,
    exact: bool = False,
    check_dtype: bool = True,
    prefix: str = "",
) -> list[str]:
    """Every difference between two containers, one message per field (empty: they match)."""
    if type(actual) is not type(expected):
        return [f"{prefix}container: actual is a {type(actual).__name__}, expected a {type(expected).__name__}"]
    out: list[str] = []
    mismatch = functools.partial(tensor_mismatch, atol=atol, rtol=rtol, exact=exact, check_dtype=check_dtype)

    def add(msg: Optional[str]) -> None:
        if msg is not None:
            out.append(prefix + msg)

    if isinstance(expected, GraphsTuple):
        assert isinstance(actual, GraphsTuple)
        for name in ("n_node", "n_edge", "senders", "receivers"):
            add(tensor_mismatch(name, getattr(actual, name), getattr(expected, name), exact=True))
        if out:  # structure differs: feature rows would not line up
            return out
        node_graph, edge_graph = expected.node_graph_index(), expected.edge_graph_index()
        add(mismatch("nodes", actual.nodes, expected.nodes, row_graph=node_graph))
        add(mismatch("edges", actual.edges, expected.edges, row_graph=edge_graph))
        add(mismatch("globals", actual.globals, expected.globals))
        return out

    assert isinstance(actual, HeteroGraphsTuple) and isinstance(expected, HeteroGraphsTuple)
    if set(actual.node_types) != set(expected.node_types):
        out.append(f"{prefix}node types: actual {sorted(actual.node_types)}, expected {sorted(expected.node_types)}")
    if set(actual.edge_types) != set(expected.edge_types):
        out.append(
            f"{prefix}edge types: actual {sorted(map(str, actual.edge_types))}, "
            f"expected {sorted(map(str, expected.edge_types))}"
        )
    if out:
        return out
    for t in expected.node_types:
        add(tensor_mismatch(f"n_node[{t!r}]", actual.n_node[t], expected.n_node[t], exact=True))
    for et in expected.edge_types:
        add(tensor_mismatch(f"n_edge[{et}]", actual.n_edge[et], expected.n_edge[et], exact=True))
        add(tensor_mismatch(f"senders[{et}]", actual.senders[et], expected.senders[et], exact=True))
        add(tensor_mismatch(f"receivers[{et}]", actual.receivers[et], expected.receivers[et], exact=True))
    if out:
        return out
    for t in expected.node_types:
        add(
            mismatch(
                f"nodes[{t!r}]", actual.nodes.get(t), expected.nodes.get(t), row_graph=expected.node_graph_index(t)
            )
        )
    for et in expected.edge_types:
        add(
            mismatch(
                f"edges[{et}]", actual.edges.get(et), expected.edges.get(et), row_graph=expected.edge_graph_index(et)
            )
        )
    add(mismatch("globals", actual.globals, expected.globals))
    return out


def _raise(problems: list[str], header: str, msg: str) -> None:
    if problems:
        lead = f"{msg}: " if msg else ""
        raise AssertionError(lead + header + ":\n  " + "\n  ".join(problems))


def assert_graphs_close(
    actual: AnyGraph,
    expected: AnyGraph,
    atol: Optional[float] = None,
    rtol: Optional[float] = None,
    *,
    check_dtype: bool = True,
    msg: str = "",
) -> None:
    """Assert two containers hold the same graphs, features within tolerance.

    Index fields must be equal; features must satisfy ``|actual - expected| <= atol + rtol *
    |expected|`` elementwise (defaults: :func:`default_tolerances` of each field's dtype), both
    ``None`` or both present with equal shapes (and dtypes if ``check_dtype``). Hetero containers
    must have the same node and edge types (order ignored); a node type missing from ``nodes``
    counts as ``None``. Raises ``AssertionError`` listing each differing field, its worst element
    and the graph it is in; ``msg`` is prepended.
    """
    _raise(graph_mismatches(actual, expected, atol=atol, rtol=rtol, check_dtype=check_dtype), "graphs differ", msg)


def assert_graphs_equal(actual: AnyGraph, expected: AnyGraph, *, check_dtype: bool = True, msg: str = "") -> None:
    """Assert two containers are exactly equal (NaN equals NaN at the same place).

    Same checks and messages as :func:`assert_graphs_close` with zero tolerance.
    """
    _raise(graph_mismatches(actual, expected, exact=True, check_dtype=check_dtype), "graphs differ", msg)
