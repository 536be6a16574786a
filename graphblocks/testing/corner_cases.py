"""Small hand-built batches that hold the corner cases graph code gets wrong (jraph style).

:func:`corner_case_batch` (a :class:`~graphblocks.GraphsTuple` of 4 graphs):

=====  =======  =======  ====================================================================
graph  n_node   n_edge   what it tests
=====  =======  =======  ====================================================================
0      0        0        an empty graph: its globals must still be updated; every aggregate
                         over it is 0
1      3        0        nodes but no edges: received/sent edge aggregates are 0 for every
                         reducer (never ``inf``); node features are all negative so a
                         ``max`` over nodes that defaulted to 0 would show
2      1        1        a single node with a self loop (it is its own sender and receiver);
                         edge features are all positive so a ``min`` that defaulted to 0 shows
3      5        5        multi-edges (``0->1`` twice), a 2-cycle (``1->2``, ``2->1``), a self
                         loop (``3->3``), a send-only node (0) and an isolated node (4); edge
                         features are all negative, node features all positive
=====  =======  =======  ====================================================================

:func:`hetero_corner_case_batch` (a :class:`~graphblocks.HeteroGraphsTuple` of 4 graphs) has
node types ``"a"``, ``"b"`` and ``"source"`` (send-only: it is the ``src`` of an edge type and
the ``dst`` of none, so a node update must still give it new features) and edge types
``a->a``, ``a->b``, ``source->a`` and ``b->b`` (which has no edge in any graph):

=====  ==================  ============================================================
graph  nodes a / b / src   edges
=====  ==================  ============================================================
0      0 / 0 / 0           none: an empty graph
1      2 / 1 / 0           none: nodes but no edges, a type without nodes
2      1 / 0 / 1           ``a->a`` self loop; ``source->a`` twice (multi-edge)
3      3 / 2 / 2           ``a->a`` 0->1, 1->2; ``a->b`` 0->0, 2->0 (b node 1 isolated);
                           ``source->a`` 0->1, 1->1, 0->1 (multi-edge); a node 0 receives none
=====  ==================  ============================================================

Feature values are drawn from a seeded generator, so the batches are the same on every call.
Every node type has ``node_size`` features and every edge type ``edge_size`` (equal widths, so
``type_combine`` other than ``"concat"`` works on them).
"""

from __future__ import annotations

from typing import Sequence, Union

import torch
from torch import Tensor

from ..graphs import EdgeType, GraphsTuple, HeteroGraphsTuple

__all__ = ["corner_case_batch", "hetero_corner_case_batch"]


def _features(gen: torch.Generator, rows: int, width: int, dtype: torch.dtype, sign: int = 0) -> Tensor:
    x = torch.randn(rows, width, generator=gen, dtype=torch.float64)
    if sign > 0:
        x = x.abs() + 0.5
    elif sign < 0:
        x = -(x.abs() + 0.5)
    return x.to(dtype)


def _i64(values: Sequence[int]) -> Tensor:
    return torch.tensor(values, dtype=torch.int64)


def corner_case_batch(
    dtype: torch.dtype = torch.float32,
    node_size: int = 3,
    edge_size: int = 2,
    global_size: int = 2,
    seed: int = 0,
    device: Union[str, torch.device] = "cpu",
) -> GraphsTuple:
    """A ``GraphsTuple`` of 4 graphs with the corner cases of the module docstring.

    Shapes: ``nodes [9, node_size]``, ``edges [6, edge_size]``, ``globals [4, global_size]``,
    ``n_node = [0, 3, 1, 5]``, ``n_edge = [0, 0, 1, 5]``; features of ``dtype``.
    """
    gen = torch.Generator().manual_seed(seed)
    n_node, n_edge = [0, 3, 1, 5], [0, 0, 1, 5]
    nodes = torch.cat(
        [
            _features(gen, 3, node_size, dtype, sign=-1),  # graph 1: all negative
            _features(gen, 1, node_size, dtype),  # graph 2
            _features(gen, 5, node_size, dtype, sign=+1),  # graph 3: all positive
        ]
    )
    edges = torch.cat(
        [
            _features(gen, 1, edge_size, dtype, sign=+1),  # graph 2: all positive
            _features(gen, 5, edge_size, dtype, sign=-1),  # graph 3: all negative
        ]
    )
    # graph 2 is node 3; graph 3 holds nodes 4..8
    senders = _i64([3, 4 + 0, 4 + 0, 4 + 1, 4 + 2, 4 + 3])
    receivers = _i64([3, 4 + 1, 4 + 1, 4 + 2, 4 + 1, 4 + 3])
    graph = GraphsTuple(
        nodes=nodes,
        edges=edges,
        senders=senders,
        receivers=receivers,
        globals=_features(gen, 4, global_size, dtype),
        n_node=_i64(n_node),
        n_edge=_i64(n_edge),
    )
    return graph.validate().to(device)


#: The edge types of :func:`hetero_corner_case_batch`.
HETERO_CORNER_EDGE_TYPES = (
    EdgeType("a", "a"),
    EdgeType("a", "b"),
    EdgeType("source", "a"),
    EdgeType("b", "b"),
)


def hetero_corner_case_batch(
    dtype: torch.dtype = torch.float32,
    node_size: int = 3,
    edge_size: int = 2,
    global_size: int = 2,
    seed: int = 0,
    device: Union[str, torch.device] = "cpu",
) -> HeteroGraphsTuple:
    """A ``HeteroGraphsTuple`` of 4 graphs with the corner cases of the module docstring.

    Node types ``"a"`` (``n_node [0, 2, 1, 3]``), ``"b"`` (``[0, 1, 0, 2]``), ``"source"``
    (``[0, 0, 1, 2]``, send-only); edge types ``a->a`` (``n_edge [0, 0, 1, 2]``), ``a->b``
    (``[0, 0, 0, 2]``), ``source->a`` (``[0, 0, 2, 3]``), ``b->b`` (``[0, 0, 0, 0]``). Every node
    type has ``[N_t, node_size]`` features, every edge type ``[E_r, edge_size]``, globals
    ``[4, global_size]``.
    """
    gen = torch.Generator().manual_seed(seed)
    aa, ab, sa, bb = HETERO_CORNER_EDGE_TYPES
    n_node = {"a": [0, 2, 1, 3], "b": [0, 1, 0, 2], "source": [0, 0, 1, 2]}
    # Offsets of graph 2 and 3 per node type: a: 2, 3; b: 1, 1; source: 0, 1.
    senders = {
        aa: [2 + 0, 3 + 0, 3 + 1],
        ab: [3 + 0, 3 + 2],
        sa: [0, 0, 1 + 0, 1 + 1, 1 + 0],
        bb: [],
    }
    receivers = {
        aa: [2 + 0, 3 + 1, 3 + 2],
        ab: [1 + 0, 1 + 0],
        sa: [2 + 0, 2 + 0, 3 + 1, 3 + 1, 3 + 1],
        bb: [],
    }
    n_edge = {aa: [0, 0, 1, 2], ab: [0, 0, 0, 2], sa: [0, 0, 2, 3], bb: [0, 0, 0, 0]}
    nodes = {t: _features(gen, sum(c), node_size, dtype) for t, c in n_node.items()}
    edges = {et: _features(gen, sum(c), edge_size, dtype) for et, c in n_edge.items()}
    graph = HeteroGraphsTuple(
        nodes=nodes,
        n_node={t: _i64(c) for t, c in n_node.items()},
        edges=edges,
        senders={et: _i64(v) for et, v in senders.items()},
        receivers={et: _i64(v) for et, v in receivers.items()},
        n_edge={et: _i64(c) for et, c in n_edge.items()},
        globals=_features(gen, 4, global_size, dtype),
    )
    return graph.validate().to(device)
