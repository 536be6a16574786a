"""Property checks for graph modules: permutation equivariance and batching consistency.

:func:`assert_permutation_equivariant` checks that a module's node and edge outputs follow a
permutation of its input nodes/edges (within each graph) and that its per-graph outputs do not
change. :func:`assert_batch_consistent` checks that a module run on a batch gives what it gives on
each graph alone. Both accept homogeneous and heterogeneous graphs.

Module outputs
--------------
The module is called as ``module(graph)``. Its result may be

- a graph container (``GraphsTuple`` / ``HeteroGraphsTuple``) with the input's ``n_node`` and
  ``n_edge``, as graph blocks return: ``nodes`` and ``edges`` must permute with the input,
  ``globals`` must stay the same, ``senders``/``receivers`` must be relabelled like the input's;
- a tensor, by default of per-node outputs ``[N, ...]`` (row ``i`` belongs to node ``i``);
- a tuple or list of these (for example ``(per-node actions, per-graph values)``).

``output_kinds`` says what each tensor is: ``"nodes"``, ``"edges"``, ``"globals"`` (``[G, ...]``,
invariant), ``"graph"`` (a container), or for heterogeneous graphs ``("nodes", node_type)`` and
``("edges", edge_type)``. A single kind applies to a single output; a sequence gives one kind
per element of a tuple/list output. By default containers are ``"graph"`` and tensors
``"nodes"`` (for hetero graphs: of the only node type, else pass ``output_kinds``).

The module runs under ``torch.no_grad()``; put modules with dropout (or other randomness) in
``eval()`` mode first. Modules that mix rows across graphs (batch norm over the batch) fail
:func:`assert_batch_consistent` by design.
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Union

import torch
from torch import Tensor

from ..graphs import AnyGraph, EdgeType, GraphsTuple, HeteroGraphsTuple
from .compare import graph_mismatches, tensor_mismatch
from .permutations import (
    _graph_order,
    permute_edges,
    permute_nodes,
    random_edge_permutation,
    random_graph_permutation,
    random_node_permutation,
    shuffle_graphs,
)

__all__ = ["OutputKind", "assert_batch_consistent", "assert_permutation_equivariant"]

#: ``"graph" | "nodes" | "edges" | "globals" | ("nodes", node_type) | ("edges", edge_type)``
OutputKind = Union[str, tuple[str, Any]]

# A normalized kind ``(kind, type)``: the type is a node type name, an EdgeType, or None (homogeneous graphs).
_Kind = tuple[str, Any]
# ``(label, kind, value)`` of one output: the value is a graph container (kind "graph") or a tensor.
_Output = tuple[str, _Kind, Any]

_KINDS = ("graph", "nodes", "edges", "globals")


# ----------------------------------------------------------------------------- outputs


def _normalize_kind(kind: OutputKind, graph: AnyGraph, what: str) -> _Kind:
    """``(kind, type)``: type is a node type / edge type for hetero graphs, else ``None``."""
    if isinstance(kind, tuple) and len(kind) == 2 and kind[0] in ("nodes", "edges"):
        if not isinstance(graph, HeteroGraphsTuple):
            raise ValueError(f"output_kinds: {kind!r} names a type, which only heterogeneous graphs have")
        if kind[0] == "nodes":
            if kind[1] not in graph.n_node:
                raise ValueError(f"output_kinds: unknown node type {kind[1]!r}; the graph has {list(graph.node_types)}")
            return ("nodes", kind[1])
        et = EdgeType.coerce(kind[1])
        if et not in graph.n_edge:
            raise ValueError(
                f"output_kinds: unknown edge type {et}; the graph has {[str(e) for e in graph.edge_types]}"
            )
        return ("edges", et)
    if kind not in _KINDS:
        raise ValueError(f"output_kinds: expected one of {list(_KINDS)} or ('nodes'|'edges', type), got {kind!r}")
    if isinstance(graph, HeteroGraphsTuple) and kind in ("nodes", "edges"):
        types = graph.node_types if kind == "nodes" else graph.edge_types
        if len(types) != 1:
            raise ValueError(
                f"{what} is a tensor of kind {kind!r} but the graph has {len(types)} {kind[:-1]} types; "
                f"pass output_kinds=({kind!r}, <type>)"
            )
        return (kind, types[0])
    return (kind, None)


def _flatten_outputs(result: Any, output_kinds: Optional[Any], graph: AnyGraph) -> list[_Output]:
    """``[(label, (kind, type), value)]`` for each output of the module."""
    if isinstance(result, (tuple, list)):  # graph containers are not tuples
        values = list(result)
        if output_kinds is None:
            kinds = [None] * len(values)
        elif isinstance(output_kinds, (tuple, list)):
            kinds = list(output_kinds)
        else:
            raise ValueError(
                f"output_kinds: the module returned {len(values)} outputs; pass one kind per output "
                f"(a list or tuple), got {output_kinds!r}"
            )
        if len(kinds) != len(values):
            raise ValueError(f"output_kinds: got {len(kinds)} kinds for a module returning {len(values)} outputs")
        labels = [f"output[{i}]" for i in range(len(values))]
    else:
        values, kinds, labels = [result], [output_kinds], ["output"]
    out: list[_Output] = []
    for label, kind, value in zip(labels, kinds, values):
        if isinstance(value, (GraphsTuple, HeteroGraphsTuple)):
            if kind not in (None, "graph"):
                raise ValueError(f"output_kinds: {label} is a graph container, expected kind 'graph', got {kind!r}")
            if type(value) is not type(graph):
                raise ValueError(f"{label}: the module returned a {type(value).__name__} for a {type(graph).__name__}")
            out.append((label, ("graph", None), value))
        elif isinstance(value, Tensor):
            k = _normalize_kind("nodes" if kind is None else kind, graph, label)
            if k[0] == "graph":
                raise ValueError(f"output_kinds: {label} is a tensor, not a graph container")
            out.append((label, k, value))
        else:
            raise ValueError(
                f"{label}: expected a graph container or a tensor from the module, got {type(value).__name__}"
            )
    return out


def _same_structure(label: str, out: AnyGraph, graph: AnyGraph) -> None:
    if isinstance(graph, GraphsTuple):
        assert isinstance(out, GraphsTuple)  # _flatten_outputs checked the container type
        same = torch.equal(out.n_node, graph.n_node) and torch.equal(out.n_edge, graph.n_edge)
    else:
        assert isinstance(out, HeteroGraphsTuple)
        same = (
            set(out.n_node) == set(graph.n_node)
            and set(out.n_edge) == set(graph.n_edge)
            and all(torch.equal(out.n_node[t], graph.n_node[t]) for t in graph.n_node)
            and all(torch.equal(out.n_edge[et], graph.n_edge[et]) for et in graph.n_edge)
        )
    if not same:
        raise ValueError(
            f"{label}: the output graph has other node/edge counts (n_node, n_edge) than the input; "
            "the equivariance check needs a module that keeps the graph structure"
        )


def _rows(kind: _Kind, graph: AnyGraph) -> tuple[int, Optional[Tensor]]:
    """Expected number of rows of a tensor output and the graph id of each row."""
    k, t = kind
    if isinstance(graph, HeteroGraphsTuple):
        if k == "nodes":
            return graph.num_nodes[t], graph.node_graph_index(t)
        if k == "edges":
            return graph.num_edges[t], graph.edge_graph_index(t)
    else:
        if k == "nodes":
            return graph.num_nodes, graph.node_graph_index()
        if k == "edges":
            return graph.num_edges, graph.edge_graph_index()
    return graph.num_graphs, None


def _kind_label(label: str, kind: _Kind) -> str:
    k, t = kind
    if t is None:
        return f"{label} ({k})"
    return f"{label} ({k} of type {t!r})" if k == "nodes" else f"{label} ({k} of type {t})"


def _check_rows(label: str, kind: _Kind, value: Tensor, graph: AnyGraph) -> None:
    rows, _ = _rows(kind, graph)
    if value.dim() == 0 or value.shape[0] != rows:
        row = kind[0][:-1] if kind[0] != "globals" else "graph"
        raise ValueError(
            f"{_kind_label(label, kind)}: expected {rows} rows (one per {row}), "
            f"got shape {tuple(value.shape)}; pass output_kinds to say what the output is"
        )


# ----------------------------------------------------------------------------- transforms


class _Transform:
    """One symmetry: how to change the input, and how each kind of output must follow."""

    def __init__(self, name: str, graph: AnyGraph, kind: str, perm: Any) -> None:
        self.name, self.graph, self.kind, self.perm = name, graph, kind, perm
        if kind == "graphs":
            self.graph_perm = perm
            # The new row order of each node/edge kind: one [rows] tensor, or one per type (hetero).
            self.node_order: Any
            self.edge_order: Any
            if isinstance(graph, HeteroGraphsTuple):
                self.node_order = {t: _graph_order(c, perm) for t, c in graph.n_node.items()}
                self.edge_order = {et: _graph_order(c, perm) for et, c in graph.n_edge.items()}
            else:
                self.node_order = _graph_order(graph.n_node, perm)
                self.edge_order = _graph_order(graph.n_edge, perm)

    def graph_in(self, graph: AnyGraph) -> AnyGraph:
        if self.kind == "nodes":
            return permute_nodes(graph, self.perm)
        if self.kind == "edges":
            return permute_edges(graph, self.perm)
        return shuffle_graphs(graph, self.perm)

    def tensor(self, kind: _Kind, value: Tensor) -> Tensor:
        k, t = kind
        if self.kind == "nodes" and k == "nodes" or self.kind == "edges" and k == "edges":
            perm = self.perm[t] if t is not None else self.perm
        elif self.kind == "graphs":
            if k == "nodes":
                perm = self.node_order[t] if t is not None else self.node_order
            elif k == "edges":
                perm = self.edge_order[t] if t is not None else self.edge_order
            else:
                perm = self.graph_perm
        else:
            return value  # invariant under this transform
        return value.index_select(0, perm.to(value.device))


def _avoid_identity(perm: Tensor, counts: Tensor) -> Tensor:
    """``perm``, or if it is the identity, a cyclic shift inside every segment of 2+ rows.

    Small graphs often draw the identity, which would check nothing.
    """
    n = perm.shape[0]
    if n < 2 or not torch.equal(perm, torch.arange(n, device=perm.device)):
        return perm
    shifted = perm.clone()
    start = 0
    for c in counts.tolist():
        if c >= 2:
            shifted[start : start + c] = torch.roll(perm[start : start + c], -1)
        start += c
    return shifted


def _nontrivial(perm: Any, counts: Any) -> Any:
    if isinstance(perm, dict):
        return {k: _avoid_identity(p, counts[k]) for k, p in perm.items()}
    return _avoid_identity(perm, counts)


def _make_transforms(
    graph: AnyGraph, generator: torch.Generator, nodes: bool, edges: bool, graphs: bool
) -> list[_Transform]:
    out = []
    if nodes:
        perm = _nontrivial(random_node_permutation(graph, generator), graph.n_node)
        out.append(_Transform("a random node permutation within each graph", graph, "nodes", perm))
    if edges:
        perm = _nontrivial(random_edge_permutation(graph, generator), graph.n_edge)
        out.append(_Transform("a random edge permutation within each graph", graph, "edges", perm))
    if graphs:
        G = graph.num_graphs
        perm = _avoid_identity(random_graph_permutation(graph, generator), torch.tensor([G]))
        out.append(_Transform("a random reordering of the graphs in the batch", graph, "graphs", perm))
    return out


def _perm_summary(transform: _Transform) -> str:
    perm = transform.perm
    if isinstance(perm, dict):
        text = ", ".join(f"{k}: {v.tolist()}" for k, v in perm.items())
        return "{" + text + "}"
    return str(perm.tolist())


def _compare_outputs(
    expected_outputs: list[_Output],
    actual_outputs: list[_Output],
    transform: _Transform,
    permuted: AnyGraph,
    atol: Optional[float],
    rtol: Optional[float],
) -> list[str]:
    problems: list[str] = []
    for (label, kind, out), (_, _, out_p) in zip(expected_outputs, actual_outputs):
        if kind[0] == "graph":
            if type(out_p) is not type(out):
                problems.append(
                    f"{label}: a {type(out_p).__name__} on the permuted input, a {type(out).__name__} before"
                )
                continue
            expected = transform.graph_in(out)
            problems += graph_mismatches(out_p, expected, atol=atol, rtol=rtol, prefix=f"{label} ")
        else:
            if not isinstance(out_p, Tensor) or tuple(out_p.shape) != tuple(out.shape):
                shape = tuple(out_p.shape) if isinstance(out_p, Tensor) else type(out_p).__name__
                problems.append(
                    f"{_kind_label(label, kind)}: shape {shape} on the permuted input, {tuple(out.shape)} before"
                )
                continue
            _, row_graph = _rows(kind, permuted)
            msg = tensor_mismatch(
                _kind_label(label, kind), out_p, transform.tensor(kind, out), atol=atol, rtol=rtol, row_graph=row_graph
            )
            if msg is not None:
                problems.append(msg)
    return problems


def _call(module: Callable[[AnyGraph], Any], graph: AnyGraph, output_kinds: Any) -> list[_Output]:
    with torch.no_grad():
        result = module(graph)
    outputs = _flatten_outputs(result, output_kinds, graph)
    for label, kind, value in outputs:
        if kind[0] == "graph":
            _same_structure(label, value, graph)
        else:
            _check_rows(label, kind, value, graph)
    return outputs


def assert_permutation_equivariant(
    module: Callable[[AnyGraph], Any],
    graph: AnyGraph,
    atol: Optional[float] = None,
    rtol: Optional[float] = None,
    seed: int = 0,
    *,
    trials: int = 1,
    nodes: bool = True,
    edges: bool = True,
    graphs: bool = False,
    output_kinds: Optional[Any] = None,
) -> None:
    """Assert ``module`` commutes with node and edge permutations within graphs.

    For each of ``trials`` rounds (generator seeded with ``seed + round``) it draws a random
    node permutation within each graph (within each node type for hetero graphs), a random edge
    permutation within each graph (within each edge type) and, if ``graphs``, a random order of
    the graphs of the batch (a drawn identity is replaced by a cyclic shift within every graph
    of two or more rows, so small graphs are still tested), and checks separately for each that

    - node outputs ``[N, ...]`` equal the original outputs permuted the same way,
    - edge outputs ``[E, ...]`` follow an edge permutation and do not change under a node one,
    - per-graph outputs (``globals [G, ...]``) do not change (they follow a graph reordering),
    - returned containers hold the same graphs (relabelled ``senders``/``receivers``).

    Args:
        module: ``module(graph)``, returning a container, a tensor or a tuple of these (see the
            module docstring of :mod:`graphblocks.testing.equivariance`).
        graph: the input batch (``GraphsTuple`` or ``HeteroGraphsTuple``).
        atol, rtol: tolerance of the comparisons; ``None``: by dtype (``1e-5, 1e-4`` for
            float32, ``1e-10, 1e-7`` for float64). Sums in another order round differently.
        seed: seed of the permutations, for reproducible failures.
        trials: number of rounds of random permutations.
        nodes, edges, graphs: which symmetries to check.
        output_kinds: what the outputs are (``"nodes"``, ``"edges"``, ``"globals"``, ``"graph"``,
            ``("nodes", node_type)``, ``("edges", edge_type)``, or a sequence of them).

    Raises:
        AssertionError: naming the symmetry, the seed, the permutation, and for each output field
            that breaks it the field (and node/edge type), the number of differing elements, the
            max abs difference, its position and graph.
        ValueError: the output cannot be checked (wrong rows for its kind, changed structure).
    """
    reference = _call(module, graph, output_kinds)
    failures = []
    for trial in range(trials):
        generator = torch.Generator().manual_seed(seed + trial)
        for transform in _make_transforms(graph, generator, nodes, edges, graphs):
            permuted = transform.graph_in(graph)
            outputs = _call(module, permuted, output_kinds)
            expected = reference
            problems = _compare_outputs(expected, outputs, transform, permuted, atol, rtol)
            if problems:
                failures.append(
                    f"not equivariant under {transform.name} (seed {seed + trial}, perm "
                    f"{_perm_summary(transform)}):\n    " + "\n    ".join(problems)
                )
    if failures:
        name = type(module).__name__
        raise AssertionError(f"{name} is not permutation equivariant on {graph!r}:\n  " + "\n  ".join(failures))


def _batch_outputs(outputs_per_graph: list[list[_Output]]) -> list[_Output]:
    from ..utils import batch

    merged = []
    for i, (label, kind, _) in enumerate(outputs_per_graph[0]):
        values = [outs[i][2] for outs in outputs_per_graph]
        merged.append((label, kind, batch(values) if kind[0] == "graph" else torch.cat(values, dim=0)))
    return merged


def assert_batch_consistent(
    module: Callable[[AnyGraph], Any],
    graph: AnyGraph,
    atol: Optional[float] = None,
    rtol: Optional[float] = None,
    *,
    output_kinds: Optional[Any] = None,
) -> None:
    """Assert ``module(graph)`` equals the module run on each graph of the batch alone, re-batched.

    Graph blocks never mix graphs, so the outputs on a batch of ``G`` graphs must be the
    concatenation (:func:`graphblocks.batch` for containers, ``torch.cat`` along rows for tensors)
    of the outputs on the ``G`` one-graph containers :func:`graphblocks.get_graph` gives.
    ``atol``/``rtol``/``output_kinds`` as in :func:`assert_permutation_equivariant`. A batch
    without graphs passes. Raises ``AssertionError`` naming the differing fields.
    """
    from ..utils import get_graph

    if graph.num_graphs == 0:
        return
    reference = _call(module, graph, output_kinds)
    singles = [_call(module, get_graph(graph, i), output_kinds) for i in range(graph.num_graphs)]
    merged = _batch_outputs(singles)
    problems: list[str] = []
    for (label, kind, out), (_, _, expected) in zip(reference, merged):
        if kind[0] == "graph":
            problems += graph_mismatches(out, expected, atol=atol, rtol=rtol, prefix=f"{label} ")
        else:
            _, row_graph = _rows(kind, graph)
            msg = tensor_mismatch(_kind_label(label, kind), out, expected, atol=atol, rtol=rtol, row_graph=row_graph)
            if msg is not None:
                problems.append(msg)
    if problems:
        raise AssertionError(
            f"{type(module).__name__} on the batch differs from the module on each graph alone "
            f"(on {graph!r}):\n  " + "\n  ".join(problems)
        )
