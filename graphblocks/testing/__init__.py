"""Testing kit for graph modules built on :mod:`graphblocks` (public; import ``graphblocks.testing``).

Strategies (need ``hypothesis``, the ``[test]`` extra; imported on first use)
    :func:`graphs_tuples`, :func:`hetero_graphs_tuples`: random batches with empty graphs,
    isolated nodes, self-loops, multi-edges, optional fields, float32/float64.

Permutations (new row ``i`` is old row ``perm[i]``; node/edge permutations stay within graphs)
    :func:`permute_nodes`, :func:`permute_edges`, :func:`shuffle_graphs` and the random
    :func:`random_node_permutation`, :func:`random_edge_permutation`,
    :func:`random_graph_permutation`.

Assertions (raise ``AssertionError`` with the field, type, max abs difference and position)
    :func:`assert_permutation_equivariant`, :func:`assert_batch_consistent`,
    :func:`assert_graphs_close`, :func:`assert_graphs_equal`, and :func:`tensor_mismatch`.

Corner cases
    :func:`corner_case_batch`, :func:`hetero_corner_case_batch`: small hand-built batches with
    an empty graph, a graph without edges, a self loop, isolated nodes, multi-edges and (hetero)
    a send-only node type.

Everything but the strategies works without ``hypothesis`` installed.
"""

from __future__ import annotations

from typing import Any

from .compare import assert_graphs_close, assert_graphs_equal, default_tolerances, tensor_mismatch
from .corner_cases import HETERO_CORNER_EDGE_TYPES, corner_case_batch, hetero_corner_case_batch
from .equivariance import OutputKind, assert_batch_consistent, assert_permutation_equivariant
from .permutations import (
    Permutation,
    permute_edges,
    permute_nodes,
    random_edge_permutation,
    random_graph_permutation,
    random_node_permutation,
    shuffle_graphs,
)

__all__ = [
    # hypothesis strategies (lazy)
    "graphs_tuples",
    "hetero_graphs_tuples",
    # permutations
    "Permutation",
    "permute_edges",
    "permute_nodes",
    "random_edge_permutation",
    "random_graph_permutation",
    "random_node_permutation",
    "shuffle_graphs",
    # assertions
    "OutputKind",
    "assert_batch_consistent",
    "assert_graphs_close",
    "assert_graphs_equal",
    "assert_permutation_equivariant",
    "default_tolerances",
    "tensor_mismatch",
    # corner cases
    "HETERO_CORNER_EDGE_TYPES",
    "corner_case_batch",
    "hetero_corner_case_batch",
]

_STRATEGIES = ("graphs_tuples", "hetero_graphs_tuples")


def _missing_hypothesis(name: str, error: ImportError) -> Any:
    def strategy(*args: Any, **kwargs: Any) -> Any:  # noqa: ARG001 (stands in for any strategy's signature)
        raise ImportError(
            f"graphblocks.testing.{name} needs the hypothesis package (pip install 'torch-graphblocks[testing]' "
            f"or pip install hypothesis): {error}"
        )

    strategy.__name__ = name
    strategy.__doc__ = f"Unavailable: {name} needs hypothesis, which failed to import ({error})."
    return strategy


def __getattr__(name: str) -> Any:
    # The strategies import hypothesis, so they load on first access only: the rest of the kit
    # works without hypothesis (and ``from graphblocks.testing import *`` too; calling a
    # strategy then raises ImportError).
    if name in _STRATEGIES:
        try:
            from . import strategies
        except ImportError as e:
            return _missing_hypothesis(name, e)
        value = getattr(strategies, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
