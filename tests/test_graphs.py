"""GraphsTuple / HeteroGraphsTuple / EdgeType: construction, validation errors, functional updates."""

from __future__ import annotations

import pytest
import torch

import graphblocks as gb
from graphblocks import EdgeType, GraphsTuple, GraphValidationError, HeteroGraphsTuple
from graphblocks.testing import assert_graphs_equal, corner_case_batch, hetero_corner_case_batch


def i64(*values):
    return torch.tensor(values, dtype=torch.int64)


def two_graphs(**overrides):
    """Graph 0: nodes 0-1, edge 0->1; graph 1: nodes 2-4, edges 2->3, 4->4."""
    fields = dict(
        nodes=torch.randn(5, 3),
        edges=torch.randn(3, 2),
        senders=i64(0, 2, 4),
        receivers=i64(1, 3, 4),
        globals=torch.randn(2, 4),
        n_node=i64(2, 3),
        n_edge=i64(1, 2),
    )
    fields.update(overrides)
    return GraphsTuple(**fields)


def test_valid_graph_and_sizes():
    g = two_graphs().validate()
    assert (g.num_graphs, g.num_nodes, g.num_edges) == (2, 5, 3)
    assert g.node_graph_index().tolist() == [0, 0, 1, 1, 1]
    assert g.edge_graph_index().tolist() == [0, 1, 1]
    assert g.device == torch.device("cpu")
    assert "num_graphs=2" in repr(g) and "nodes=[5, 3]" in repr(g)
    assert issubclass(GraphValidationError, ValueError)


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"nodes": torch.ones(5, 3, dtype=torch.int64)}, "nodes"),  # wrong dtype
        ({"edges": torch.ones(3, 2, dtype=torch.bool)}, "edges"),
        ({"globals": torch.ones(2, 4, dtype=torch.int32)}, "globals"),
        ({"senders": i64(0, 2, 4).int()}, "senders"),
        ({"receivers": torch.tensor([1.0, 3.0, 4.0])}, "receivers"),
        ({"n_node": i64(2, 3).int()}, "n_node"),
        ({"nodes": torch.randn(5)}, "nodes"),  # wrong rank
        ({"edges": torch.randn(3, 2, 1)}, "edges"),
        ({"globals": torch.randn(2)}, "globals"),
        ({"senders": i64(0, 2, 4).reshape(3, 1)}, "senders"),
        ({"n_edge": i64(1, 2).reshape(1, 2)}, "n_edge"),
        ({"nodes": torch.randn(6, 3)}, "nodes"),  # row count vs n_node
        ({"edges": torch.randn(2, 2)}, "edges"),
        ({"globals": torch.randn(3, 4)}, "globals"),
        ({"n_edge": i64(1, 1, 1)}, "n_edge"),  # n_edge length
        ({"senders": i64(0, 2)}, "senders"),  # vs sum(n_edge)
        ({"receivers": i64(0, 2, 3, 4)}, "receivers"),
        ({"n_node": i64(-1, 6)}, "n_node"),  # negative counts
        ({"nodes": [[1.0]]}, "nodes"),  # not a tensor
        ({"senders": [0, 2, 4]}, "senders"),
    ],
)
def test_construction_errors_name_the_field(overrides, field):
    with pytest.raises(GraphValidationError, match=rf"^{field}: expected"):
        two_graphs(**overrides)


@pytest.mark.parametrize(
    "overrides, field, detail",
    [
        ({"senders": i64(0, 2, 5)}, "senders", r"indices in \[0, 5\)"),  # out of range
        ({"receivers": i64(-1, 3, 4)}, "receivers", r"indices in \[0, 5\)"),
        (
            {"receivers": i64(2, 3, 4)},
            "receivers",
            "edge 0 \\(in graph 0\\) to point at a node of graph 0",
        ),  # crosses graphs
        ({"senders": i64(0, 1, 4)}, "senders", "edge 1 \\(in graph 1\\)"),
        ({"nodes": torch.tensor([[0.0] * 3] * 4 + [[0.0, float("nan"), 0.0]])}, "nodes", "finite values"),
        ({"edges": torch.tensor([[0.0, 0.0], [float("inf"), 0.0], [0.0, 0.0]])}, "edges", "finite values"),
        ({"globals": torch.tensor([[0.0] * 4, [0.0, 0.0, 0.0, -float("inf")]])}, "globals", "finite values"),
    ],
)
def test_validate_errors_name_the_field(overrides, field, detail):
    g = two_graphs(**overrides)  # the cheap checks pass
    with pytest.raises(GraphValidationError, match=rf"^{field}: expected .*{detail}"):
        g.validate()


def test_replace_map_to():
    g = two_graphs()
    g.node_graph_index()
    h = g.replace(nodes=torch.zeros(5, 7))
    assert h.nodes.shape == (5, 7) and h.edges is g.edges
    assert h._cache is g._cache  # same structure: derived indices are reused
    k = g.replace(senders=i64(1, 2, 4))
    assert k._cache is not g._cache and k.num_edges == 3
    with pytest.raises(GraphValidationError, match="replace: unknown field"):
        g.replace(node=None)
    with pytest.raises(GraphValidationError, match="^nodes: expected 5 rows"):
        g.replace(nodes=torch.zeros(4, 3))
    doubled = g.map(lambda t: 2 * t)
    assert torch.equal(doubled.nodes, 2 * g.nodes) and torch.equal(doubled.globals, 2 * g.globals)
    only = g.replace(globals=None).map(lambda t: t + 1, fields=["edges", "globals"])
    assert only.globals is None and torch.equal(only.nodes, g.nodes)
    d = g.to(torch.float64)
    assert d.nodes.dtype == torch.float64 and d.senders.dtype == torch.int64 and d.n_node.dtype == torch.int64
    assert_graphs_equal(d.to(torch.float32), g)


def test_empty_batch_and_empty_graphs():
    g = GraphsTuple(
        nodes=torch.zeros(0, 2),
        edges=None,
        senders=i64(),
        receivers=i64(),
        globals=torch.zeros(0, 1),
        n_node=i64(),
        n_edge=i64(),
    ).validate()
    assert (g.num_graphs, g.num_nodes, g.num_edges) == (0, 0, 0)
    out = gb.GraphNetwork(gb.MLP([3], 2), gb.MLP([3], 2), gb.MLP([3], 2), use_globals=True)(
        g.replace(edges=torch.zeros(0, 1))
    )
    assert out.globals.shape == (0, 2)
    c = corner_case_batch()
    assert c.n_node.tolist() == [0, 3, 1, 5] and c.n_edge.tolist() == [0, 0, 1, 5]


# ----------------------------------------------------------------------------- EdgeType


def test_edge_type():
    et = EdgeType("a", "b")
    assert et.rel == "to" and str(et) == "a->to->b" == gb.edge_type_key(et)
    assert EdgeType.coerce(("a", "b")) == et and EdgeType.coerce(("a", "b", "to")) == et
    assert et.reversed() == EdgeType("b", "a", "rev_to") and et.reversed("back") == EdgeType("b", "a", "back")
    for bad in ["a", ("a",), ("a", 1), ("a", "b", "c", "d"), ["a", "b"]]:
        with pytest.raises(GraphValidationError, match="edge type: expected"):
            EdgeType.coerce(bad)


# ----------------------------------------------------------------------------- HeteroGraphsTuple


def hetero(**overrides):
    """Node types a (2 + 1 nodes), b (1 + 2); edge types a->b (1 + 1), b->b (0 + 1); 2 graphs."""
    ab, bb = EdgeType("a", "b"), EdgeType("b", "b")
    fields = dict(
        nodes={"a": torch.randn(3, 2), "b": torch.randn(3, 4)},
        n_node={"a": i64(2, 1), "b": i64(1, 2)},
        edges={ab: torch.randn(2, 3), bb: torch.randn(1, 3)},
        senders={ab: i64(1, 2), bb: i64(2)},
        receivers={ab: i64(0, 1), bb: i64(1)},
        n_edge={ab: i64(1, 1), bb: i64(0, 1)},
        globals=torch.randn(2, 5),
    )
    fields.update(overrides)
    return HeteroGraphsTuple(**fields)


AB, BB = EdgeType("a", "b"), EdgeType("b", "b")


def test_hetero_valid():
    h = hetero().validate()
    assert h.node_types == ("a", "b") and h.edge_types == (AB, BB)
    assert h.num_graphs == 2 and h.num_nodes == {"a": 3, "b": 3} and h.num_edges == {AB: 2, BB: 1}
    assert h.node_graph_index("b").tolist() == [0, 1, 1]
    assert h.edge_graph_index(("b", "b")).tolist() == [1]
    plain = hetero(edges={("a", "b"): torch.randn(2, 3), ("b", "b", "to"): torch.randn(1, 3)})
    assert set(plain.edges) == {AB, BB}  # tuples normalized to EdgeType
    assert "a->to->b: [2, 3]" in repr(h)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"n_node": {}}, r"^n_node: expected at least one node type"),
        (
            {"nodes": {"a": torch.randn(3, 2), "c": torch.randn(1, 1)}},
            r"^nodes: expected node types among",
        ),  # unknown node type
        ({"nodes": {"a": torch.randn(3, 2), "b": torch.randn(2, 4)}}, r"^nodes\['b'\]: expected 3 rows"),
        ({"nodes": {"a": torch.ones(3, 2, dtype=torch.int64)}}, r"^nodes\['a'\]: expected a floating"),
        ({"nodes": {"a": torch.ones(3)}}, r"^nodes\['a'\]: expected a 2-d"),
        ({"nodes": {1: torch.ones(3, 2)}}, r"^nodes: expected str node type names"),
        ({"n_node": {"a": i64(2, 1), "b": i64(1, 2, 0)}}, r"^n_node\['b'\]: expected length 2"),
        ({"n_node": {"a": i64(2, 1), "b": i64(1, 2).int()}}, r"^n_node\['b'\]: expected dtype torch.int64"),
        (
            {"edges": {AB: torch.randn(2, 3), EdgeType("b", "a"): torch.randn(1, 3)}},
            r"^edges: expected edge types among",
        ),
        ({"edges": {AB: torch.randn(3, 3)}}, r"^edges\[a->to->b\]: expected 2 rows"),
        ({"edges": {("a",): torch.randn(3, 3)}}, r"^edges: edge type: expected"),
        ({"edges": {AB: torch.randn(2, 3), ("a", "b"): torch.randn(2, 3)}}, r"^edges: expected each edge type once"),
        ({"senders": {AB: i64(1, 2)}}, r"^senders\[b->to->b\]: expected an index tensor for every edge type"),
        ({"senders": {AB: i64(1, 2), BB: i64(2, 2)}}, r"^senders\[b->to->b\]: expected length 1"),
        ({"receivers": {AB: i64(0, 1).int(), BB: i64(1)}}, r"^receivers\[a->to->b\]: expected dtype"),
        (
            {"n_edge": {AB: i64(1, 1), BB: i64(0, 1), EdgeType("a", "z"): i64(0, 0)}},
            r"^n_edge\[a->to->z\]: expected node types",
        ),
        ({"n_edge": {AB: i64(1, 1, 0), BB: i64(0, 1)}}, r"^n_edge\[a->to->b\]: expected length 2"),
        ({"globals": torch.randn(3, 5)}, r"^globals: expected 2 rows"),
        ({"nodes": [torch.randn(3, 2)]}, r"^nodes: expected a mapping"),
    ],
)
def test_hetero_construction_errors_name_the_field(overrides, message):
    with pytest.raises(GraphValidationError, match=message):
        hetero(**overrides)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"senders": {AB: i64(1, 3), BB: i64(2)}}, r"^\[a->to->b\] senders: expected indices in \[0, 3\)"),
        ({"receivers": {AB: i64(0, 0), BB: i64(1)}}, r"^\[a->to->b\] receivers: expected edge 1 \(in graph 1\)"),
        ({"senders": {AB: i64(1, 2), BB: i64(0)}}, r"^\[b->to->b\] senders: expected edge 0 \(in graph 1\)"),
        (
            {"nodes": {"a": torch.tensor([[0.0, 0.0], [0.0, float("nan")], [0.0, 0.0]])}},
            r"^nodes\['a'\]: expected finite",
        ),
        (
            {"edges": {AB: torch.tensor([[0.0] * 3, [float("inf")] * 3]), BB: None}},
            r"^edges\[a->to->b\]: expected finite",
        ),
        ({"globals": torch.full((2, 1), float("nan"))}, r"^globals: expected finite"),
    ],
)
def test_hetero_validate_errors_name_the_field(overrides, message):
    h = hetero(**overrides)
    with pytest.raises(GraphValidationError, match=message):
        h.validate()


def test_hetero_replace_map_to():
    h = hetero()
    assert hetero(nodes={"a": torch.randn(3, 2)}).nodes.get("b") is None  # a type may be left out of nodes
    r = h.replace(globals=None)
    assert r.globals is None and r._cache is h._cache
    with pytest.raises(GraphValidationError, match="replace: unknown field"):
        h.replace(edge=None)
    m = h.map(lambda t: -t)
    assert torch.equal(m.nodes["b"], -h.nodes["b"]) and torch.equal(m.edges[AB], -h.edges[AB])
    d = h.to(torch.float64)
    assert d.nodes["a"].dtype == torch.float64 and d.senders[AB].dtype == torch.int64
    assert_graphs_equal(d.to(torch.float32), h)
    c = hetero_corner_case_batch()
    assert all(et.dst != "source" for et in c.edge_types) and any(et.src == "source" for et in c.edge_types)


def test_replace_keeps_the_structure_cache_where_the_index_tensors_are_the_same_objects():
    graph = gb.GraphsTuple(
        nodes=torch.zeros(3, 1),
        edges=torch.zeros(2, 1),
        senders=torch.tensor([0, 1]),
        receivers=torch.tensor([1, 2]),
        globals=None,
        n_node=torch.tensor([3]),
        n_edge=torch.tensor([2]),
    )
    graph.cached(("probe",), lambda: 7)
    same = graph.replace(nodes=torch.ones(3, 1), senders=graph.senders, receivers=graph.receivers, n_node=graph.n_node)
    assert same.peek_cached(("probe",)) == 7
    # an equal but other tensor may be changed later in place: the cache is not carried over
    assert graph.replace(senders=graph.senders.clone()).peek_cached(("probe",)) is None


def test_hetero_replace_keeps_the_structure_cache_for_mappings_of_the_same_tensors():
    et = gb.EdgeType("a", "b")
    graph = gb.HeteroGraphsTuple(
        nodes={"a": torch.zeros(2, 1), "b": torch.zeros(1, 1)},
        n_node={"a": torch.tensor([2]), "b": torch.tensor([1])},
        edges={et: torch.zeros(2, 1)},
        senders={et: torch.tensor([0, 1])},
        receivers={et: torch.tensor([0, 0])},
        n_edge={et: torch.tensor([2])},
    )
    graph.cached(("probe",), lambda: 7)
    copies = {name: dict(getattr(graph, name)) for name in ("senders", "receivers", "n_node", "n_edge")}
    assert graph.replace(**copies).peek_cached(("probe",)) == 7
    cloned = {k: v.clone() for k, v in graph.senders.items()}
    assert graph.replace(senders=cloned).peek_cached(("probe",)) is None
