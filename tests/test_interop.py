"""to_pyg / from_pyg and to_networkx / from_networkx, against real torch_geometric and networkx objects."""

from __future__ import annotations

import sys

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import graphblocks as gb
from graphblocks import EdgeType, GraphValidationError
from graphblocks.testing import (
    assert_batch_consistent,
    assert_graphs_equal,
    assert_permutation_equivariant,
    corner_case_batch,
    graphs_tuples,
    hetero_corner_case_batch,
    hetero_graphs_tuples,
)

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KIT_SETTINGS = settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
DTYPES = st.sampled_from([torch.float32, torch.float64])

# Any field may be None; 0-node graphs, graphs without edges, self loops and multi-edges are drawn.
batches = graphs_tuples(min_graphs=1, max_graphs=4, with_nodes=None, with_edges=None, with_globals=None, dtype=DTYPES)
single_graphs = graphs_tuples(
    min_graphs=1, max_graphs=1, with_nodes=None, with_edges=None, with_globals=None, dtype=DTYPES
)
hetero_batches = hetero_graphs_tuples(
    min_graphs=1, max_graphs=3, with_nodes=None, with_edges=None, with_globals=None, send_only_type=True, dtype=DTYPES
)


@pytest.fixture(scope="module")
def pyg():
    return pytest.importorskip("torch_geometric.data")


@pytest.fixture(scope="module")
def nx():
    return pytest.importorskip("networkx")


def pyg_round_trip(graph):
    return gb.from_pyg(gb.to_pyg(graph, batched=True))


# ----------------------------------------------------------------------------- PyG, homogeneous


@SETTINGS
@given(graph=batches)
def test_pyg_round_trip(pyg, graph):
    data = gb.to_pyg(graph)
    assert isinstance(data, pyg.Batch) == (graph.num_graphs != 1)
    assert isinstance(data, pyg.Data)
    assert_graphs_equal(gb.from_pyg(data), graph)
    assert_graphs_equal(pyg_round_trip(graph), graph)


@SETTINGS
@given(graph=batches)
def test_pyg_batching_agrees_with_batch_and_unbatch(pyg, graph):
    parts = gb.unbatch(graph)
    theirs = pyg.Batch.from_data_list([gb.to_pyg(p) for p in parts])
    ours = gb.to_pyg(graph, batched=True)
    assert_graphs_equal(gb.from_pyg(theirs), graph)  # PyG's batching of the graphs == gb.batch
    for key in ("x", "edge_index", "edge_attr", "u", "batch", "ptr"):
        mine, their = ours.get(key), theirs.get(key)
        assert (mine is None) == (their is None), key
        assert mine is None or torch.equal(mine, their), key
    examples = ours.to_data_list()
    assert len(examples) == graph.num_graphs
    for example, part in zip(examples, parts):  # PyG's unbatching == gb.unbatch
        assert_graphs_equal(gb.from_pyg(example), part)


def test_pyg_fields_by_hand(pyg):
    graph = corner_case_batch()
    data = gb.to_pyg(graph)
    assert torch.equal(data.x, graph.nodes) and torch.equal(data.edge_attr, graph.edges)
    assert torch.equal(data.u, graph.globals)
    assert data.edge_index.tolist() == [graph.senders.tolist(), graph.receivers.tolist()]
    assert data.ptr.tolist() == [0, 0, 3, 4, 9] and data.num_graphs == 4
    assert data.batch.tolist() == [1, 1, 1, 2, 3, 3, 3, 3, 3]
    last = gb.to_pyg(gb.get_graph(graph, 3))
    assert isinstance(last, pyg.Data) and not isinstance(last, pyg.Batch)
    assert last.edge_index.tolist() == [[0, 0, 1, 2, 3], [1, 1, 2, 1, 3]] and last.num_nodes == 5
    assert last.u.shape == (1, 2)
    one = gb.to_pyg(gb.get_graph(graph, 3), batched=True)
    assert isinstance(one, pyg.Batch) and one.num_graphs == 1
    renamed = gb.to_pyg(graph, globals_attr="globals")
    assert torch.equal(renamed.globals, graph.globals) and "u" not in renamed
    assert_graphs_equal(gb.from_pyg(renamed, globals_attr="globals"), graph)


def test_pyg_message_flow_and_pooling_match_graphblocks(pyg):
    # senders -> edge_index[0] (source), receivers -> edge_index[1] (target): PyG's default
    # flow source_to_target aggregates at the receivers, as graphblocks does.
    conv = pytest.importorskip("torch_geometric.nn")
    graph = corner_case_batch(dtype=torch.float64)
    data = gb.to_pyg(graph)
    theirs = conv.SimpleConv(aggr="sum")(data.x, data.edge_index)
    ours = gb.received_edges_to_nodes(graph.replace(edges=graph.nodes[graph.senders]), "sum")
    assert torch.allclose(theirs, ours)
    pooled = conv.global_mean_pool(data.x, data.batch, size=data.num_graphs)
    assert torch.allclose(pooled, gb.nodes_to_globals(graph, "mean"))


def test_from_pyg_without_features_keeps_counts(pyg):
    data = pyg.Data(edge_index=torch.tensor([[0, 4], [4, 4]]), num_nodes=6)
    graph = gb.from_pyg(data)
    assert graph.nodes is None and graph.edges is None and graph.globals is None
    assert graph.n_node.tolist() == [6] and graph.n_edge.tolist() == [2]
    assert graph.senders.tolist() == [0, 4] and graph.receivers.tolist() == [4, 4]
    no_edges = gb.from_pyg(pyg.Data(x=torch.randn(3, 2)))
    assert no_edges.n_edge.tolist() == [0] and no_edges.num_nodes == 3
    b = pyg.Batch.from_data_list([pyg.Data(num_nodes=2), pyg.Data(num_nodes=0), pyg.Data(num_nodes=3)])
    batched = gb.from_pyg(b)
    assert batched.n_node.tolist() == [2, 0, 3] and batched.n_edge.tolist() == [0, 0, 0]
    assert batched.nodes is None


def test_pyg_kit_on_round_trip(pyg):
    for graph in (corner_case_batch(), hetero_corner_case_batch()):
        assert_permutation_equivariant(pyg_round_trip, graph, graphs=True)
        assert_batch_consistent(pyg_round_trip, graph)
        assert_graphs_equal(pyg_round_trip(graph), graph)


@KIT_SETTINGS
@given(graph=st.one_of(batches, hetero_batches))
def test_pyg_kit_on_drawn_graphs(pyg, graph):
    assert_permutation_equivariant(pyg_round_trip, graph)
    assert_batch_consistent(pyg_round_trip, graph)


def test_to_pyg_errors(pyg):
    graph = corner_case_batch()
    with pytest.raises(GraphValidationError, match="^graph: expected at least one graph; PyG has no batch of 0"):
        gb.to_pyg(gb.get_graph(graph, slice(0, 0)))
    with pytest.raises(GraphValidationError, match="^graph: batched=False needs a container of one graph, got 4"):
        gb.to_pyg(graph, batched=False)
    with pytest.raises(TypeError, match="^batched: expected None, True or False"):
        gb.to_pyg(graph, batched="yes")
    with pytest.raises(TypeError, match="^graph: expected a GraphsTuple or a HeteroGraphsTuple, got dict"):
        gb.to_pyg({"nodes": None})
    for bad in ("x", "edge_index", "node_index", "face", "my_batch", 3):
        with pytest.raises(GraphValidationError, match="^globals_attr: expected a str"):
            gb.to_pyg(graph, globals_attr=bad)
    with pytest.raises(GraphValidationError, match="^globals_attr: 'a' is also a node type"):
        gb.to_pyg(hetero_corner_case_batch(), globals_attr="a")


@pytest.mark.filterwarnings("ignore:Unable to accurately infer .num_nodes.")
def test_from_pyg_errors(pyg):
    x, ei = torch.randn(3, 2), torch.tensor([[0, 1], [1, 2]])
    cases = [
        (pyg.Data(x=x, edge_index=ei, y=torch.tensor([1])), r"^data: attributes \['y'\] have no graphblocks field"),
        (pyg.Data(x=x.long(), edge_index=ei), "^x: expected floating point features, got torch.int64"),
        (pyg.Data(x=x[:, 0], edge_index=ei), r"^x: expected a 2-d tensor \[num_nodes, F\], got shape \(3,\); use"),
        (pyg.Data(x=x, edge_index=ei, edge_attr=torch.ones(2)), r"^edge_attr: expected a 2-d tensor"),
        (pyg.Data(x=x, edge_index=ei, edge_attr=torch.ones(3, 1)), r"^edge_attr: expected 2 rows"),
        (pyg.Data(x=x, edge_index=torch.zeros(3, 2, dtype=torch.long)), r"^edge_index: expected a \[2, num_edges\]"),
        (pyg.Data(x=x, edge_index=ei.int()), "^edge_index: expected dtype torch.int64, got torch.int32"),
        (pyg.Data(x=x, edge_index=torch.tensor([[0], [3]])), r"^edge_index\[1\]: expected indices in \[0, 3\)"),
        (pyg.Data(x=x, edge_index=ei, u=torch.ones(2)), r"^u: expected a 2-d tensor \[one row per graph, F\]"),
        (pyg.Data(x=x, edge_index=ei, u=torch.ones(2, 1)), r"^u: expected 1 rows \(one row per graph\), got 2"),
        (pyg.Data(), "^data.num_nodes: expected it"),
    ]
    for data, message in cases:
        with pytest.raises(GraphValidationError, match=message):
            gb.from_pyg(data)
    dropped = gb.from_pyg(pyg.Data(x=x, edge_index=ei, y=torch.tensor([1]), pos=torch.ones(3, 2)), drop_extra=True)
    assert_graphs_equal(dropped, gb.from_pyg(pyg.Data(x=x, edge_index=ei)))
    with pytest.raises(TypeError, match="^data: expected a torch_geometric Data, HeteroData or Batch, got dict"):
        gb.from_pyg({"x": x})


def test_from_pyg_rejects_batches_pyg_does_not_make(pyg):
    two = pyg.Batch.from_data_list([pyg.Data(x=torch.randn(2, 1), edge_index=torch.tensor([[0], [1]]))] * 2)
    shuffled = two.clone()
    shuffled.edge_index = two.edge_index.flip(1)  # graph 1's edge before graph 0's
    with pytest.raises(GraphValidationError, match="^edge_index: expected edges grouped graph after graph"):
        gb.from_pyg(shuffled)
    across = two.clone()
    across.edge_index = torch.tensor([[0, 2], [3, 3]])  # edge 0 from graph 0 into graph 1
    with pytest.raises(
        GraphValidationError, match="^receivers: expected edge 0 .in graph 0. to point at a node of graph 0"
    ):
        gb.from_pyg(across)
    no_ptr = two.clone()
    del no_ptr.ptr
    assert_graphs_equal(gb.from_pyg(no_ptr), gb.from_pyg(two))  # batch alone gives the counts
    del no_ptr.batch
    with pytest.raises(GraphValidationError, match="^data: a Batch needs ptr or batch"):
        gb.from_pyg(no_ptr)


@pytest.mark.parametrize("fn", ["to_pyg", "from_pyg"])
def test_pyg_missing_gives_one_line_import_error(monkeypatch, fn):
    monkeypatch.setitem(sys.modules, "torch_geometric", None)
    monkeypatch.setitem(sys.modules, "torch_geometric.data", None)
    with pytest.raises(ImportError, match=rf"^{fn} needs torch_geometric \(pip install torch_geometric\)$"):
        getattr(gb, fn)(corner_case_batch())


# ----------------------------------------------------------------------------- PyG, heterogeneous


def has_all_node_features(graph):
    return all(graph.nodes.get(t) is not None for t in graph.node_types)


@SETTINGS
@given(graph=hetero_batches)
def test_pyg_hetero_round_trip_and_batching(pyg, graph):
    data = gb.to_pyg(graph)
    assert isinstance(data, pyg.HeteroData)
    assert isinstance(data, pyg.Batch) == (graph.num_graphs != 1)
    assert_graphs_equal(gb.from_pyg(data), graph)
    parts = gb.unbatch(graph)
    theirs = pyg.Batch.from_data_list([gb.to_pyg(p) for p in parts])
    assert_graphs_equal(gb.from_pyg(theirs), graph)
    # PyG 2.8 cannot split a batch with a node type that has no tensor attribute besides
    # num_nodes (pyg-team/pytorch_geometric#9537, a KeyError in separate()).
    if has_all_node_features(graph):
        for example, part in zip(gb.to_pyg(graph, batched=True).to_data_list(), parts):
            assert_graphs_equal(gb.from_pyg(example), part)


def test_pyg_hetero_edge_types_by_hand(pyg):
    a_b, a_b_alt = EdgeType("a", "b"), EdgeType("a", "b", "alt")
    graph = gb.HeteroGraphsTuple(
        nodes={"a": torch.randn(2, 3), "b": None},
        n_node={"a": torch.tensor([2]), "b": torch.tensor([3])},
        edges={a_b: torch.randn(2, 1), a_b_alt: None},
        senders={a_b: torch.tensor([0, 1]), a_b_alt: torch.tensor([1])},
        receivers={a_b: torch.tensor([2, 0]), a_b_alt: torch.tensor([1])},
        n_edge={a_b: torch.tensor([2]), a_b_alt: torch.tensor([1])},
        globals=torch.randn(1, 4),
    )
    data = gb.to_pyg(graph)
    assert sorted(data.edge_types) == [("a", "alt", "b"), ("a", "to", "b")]
    assert data["a", "to", "b"].edge_index.tolist() == [[0, 1], [2, 0]]
    assert data["a", "alt", "b"].edge_index.tolist() == [[1], [1]] and "edge_attr" not in data["a", "alt", "b"]
    assert data["b"].num_nodes == 3 and "x" not in data["b"]
    assert torch.equal(data.u, graph.globals)
    assert_graphs_equal(gb.from_pyg(data), graph)


def test_from_pyg_hetero_errors(pyg):
    def base():
        data = pyg.HeteroData()
        data["a"].x = torch.randn(2, 1)
        data["a", "to", "a"].edge_index = torch.tensor([[0], [1]])
        return data

    missing_type = base()
    missing_type["a", "to", "c"].edge_index = torch.zeros(2, 0, dtype=torch.long)
    with pytest.raises(GraphValidationError, match=r"^edge type \('a', 'to', 'c'\): node type 'c' is not among"):
        gb.from_pyg(missing_type)
    bad_shape = base()
    bad_shape["a", "to", "a"].edge_index = torch.tensor([0, 1])
    with pytest.raises(
        GraphValidationError, match=r"^data\[\('a', 'to', 'a'\)\].edge_index: expected a \[2, num_edges\]"
    ):
        gb.from_pyg(bad_shape)
    out_of_range = base()
    out_of_range["a", "to", "a"].edge_index = torch.tensor([[0], [2]])
    with pytest.raises(GraphValidationError, match=r"^data\[\('a', 'to', 'a'\)\].edge_index\[1\]: expected indices"):
        gb.from_pyg(out_of_range)
    no_index = base()
    no_index["a", "rel", "a"].edge_attr = torch.randn(2, 1)
    with pytest.raises(GraphValidationError, match=r"^edge type \('a', 'rel', 'a'\): expected an edge_index"):
        gb.from_pyg(no_index)
    extra = base()
    extra["a"].y = torch.ones(2)
    with pytest.raises(GraphValidationError, match=r"^data\['a'\]: attributes \['y'\] have no graphblocks field"):
        gb.from_pyg(extra)
    extra_global = base()
    extra_global.label = torch.ones(1)
    with pytest.raises(GraphValidationError, match=r"^data: attributes \['label'\] have no graphblocks field"):
        gb.from_pyg(extra_global)
    assert gb.from_pyg(extra_global, drop_extra=True).globals is None
    empty = pyg.HeteroData()
    with pytest.raises(GraphValidationError, match="^data: expected at least one node type"):
        gb.from_pyg(empty)

    class TwoTupleEdgeTypes(pyg.HeteroData):  # PyG itself never lists such a type; from_pyg still checks
        @property
        def edge_types(self):
            return [("a", "a")]

    with pytest.raises(GraphValidationError, match=r"^edge type \('a', 'a'\): expected a \(src, rel, dst\) tuple"):
        odd = base()
        object.__setattr__(odd, "__class__", TwoTupleEdgeTypes)  # HeteroData.__setattr__ would store it
        gb.from_pyg(odd)


# ----------------------------------------------------------------------------- networkx


def size_hints(graph):
    """What from_networkx cannot read off a graph without nodes or edges: the widths and dtype."""
    present = [t for t in (graph.nodes, graph.edges, graph.globals) if t is not None]
    return {
        "node_size": None if graph.nodes is None else graph.nodes.shape[1],
        "edge_size": None if graph.edges is None else graph.edges.shape[1],
        "dtype": present[0].dtype if present else None,
    }


def nx_round_trip(graph):
    """Each graph through networkx and back, batched again (networkx holds one graph)."""
    return gb.batch([gb.from_networkx(gb.to_networkx(g), **size_hints(g)) for g in gb.unbatch(graph)])


@SETTINGS
@given(graph=single_graphs)
def test_networkx_round_trip(nx, graph):
    g = gb.to_networkx(graph)
    assert isinstance(g, nx.MultiDiGraph)
    assert list(g.nodes) == list(range(graph.num_nodes))
    assert g.number_of_edges() == graph.num_edges
    assert sorted(g.edges(keys=True)) == sorted(
        zip(graph.senders.tolist(), graph.receivers.tolist(), range(graph.num_edges))
    )
    assert_graphs_equal(gb.from_networkx(g, **size_hints(graph)), graph)


def test_networkx_keeps_multi_edges_self_loops_and_order(nx):
    graph = gb.get_graph(corner_case_batch(), 3)  # edges 0->1 twice, 3->3, and 1->2 before 2->1
    g = gb.to_networkx(graph)
    assert g.number_of_edges(0, 1) == 2 and g.has_edge(3, 3) and g.number_of_nodes() == 5
    assert torch.equal(g.edges[0, 1, 1]["features"], graph.edges[1])
    assert torch.equal(g.nodes[4]["features"], graph.nodes[4]) and torch.equal(g.graph["features"], graph.globals[0])
    back = gb.from_networkx(g)
    assert back.senders.tolist() == [0, 0, 1, 2, 3] and back.receivers.tolist() == [1, 1, 2, 1, 3]
    assert_graphs_equal(back, graph)
    renamed = gb.to_networkx(graph, node_attr="x", edge_attr="w", graph_attr="u")
    assert set(renamed.nodes[0]) == {"x"} and set(renamed.graph) == {"u"}
    assert_graphs_equal(gb.from_networkx(renamed, node_attr="x", edge_attr="w", graph_attr="u"), graph)
    bare = gb.to_networkx(graph.replace(nodes=None, edges=None, globals=None))
    assert bare.nodes[0] == {} and bare.graph == {}
    assert_graphs_equal(gb.from_networkx(bare), graph.replace(nodes=None, edges=None, globals=None))


def test_from_networkx_of_a_user_graph(nx):
    g = nx.DiGraph()
    g.add_node("c", features=[1, 2])
    g.add_node("a", features=[3, 4])
    g.add_edge("a", "c", weight=0.5)
    g.add_edge("c", "a", weight=2.0)
    g.add_edge("c", "c", weight=1.0)
    graph = gb.from_networkx(g, edge_attr="weight").validate()
    assert graph.nodes.tolist() == [[1.0, 2.0], [3.0, 4.0]] and graph.nodes.dtype == torch.get_default_dtype()
    # networkx's edge order: grouped by sender in node order ("c" first)
    assert graph.senders.tolist() == [0, 0, 1] and graph.receivers.tolist() == [1, 0, 0]
    assert graph.edges.tolist() == [[2.0], [1.0], [0.5]] and graph.globals is None
    for keys, receivers in (((1, 0), [2, 1]), ((7, 3), [1, 2]), (("b", "a"), [1, 2])):
        m = nx.MultiDiGraph()
        m.add_nodes_from([0, 1, 2])
        m.add_edge(0, 1, key=keys[0])
        m.add_edge(0, 2, key=keys[1])
        multi = gb.from_networkx(m, edge_size=3)
        # keys 0 .. E-1 give the order (as to_networkx writes them); other keys: networkx's order
        assert multi.receivers.tolist() == receivers, keys
        assert multi.nodes is None and multi.edges is None  # edge_size only applies without edges
    empty = gb.from_networkx(nx.DiGraph(), node_size=2, edge_size=1, dtype=torch.float64)
    assert empty.nodes.shape == (0, 2) and empty.edges.shape == (0, 1) and empty.nodes.dtype == torch.float64
    assert gb.from_networkx(nx.DiGraph()).nodes is None


def test_networkx_kit_on_round_trip(nx):
    graph = corner_case_batch()
    assert_permutation_equivariant(nx_round_trip, graph, graphs=True)
    assert_batch_consistent(nx_round_trip, graph)


@KIT_SETTINGS
@given(graph=graphs_tuples(min_graphs=1, max_graphs=3, dtype=DTYPES))
def test_networkx_kit_on_drawn_graphs(nx, graph):
    assert_permutation_equivariant(nx_round_trip, graph)
    assert_batch_consistent(nx_round_trip, graph)
    assert_graphs_equal(nx_round_trip(graph), graph)


def test_networkx_errors(nx):
    graph = corner_case_batch()
    with pytest.raises(GraphValidationError, match="^graph: expected a container of one graph, got 4; convert each"):
        gb.to_networkx(graph)
    with pytest.raises(TypeError, match="^graph: expected a GraphsTuple .networkx has no node types., got Hetero"):
        gb.to_networkx(gb.get_graph(hetero_corner_case_batch(), 0))
    with pytest.raises(GraphValidationError, match="^g: expected a directed graph"):
        gb.from_networkx(nx.path_graph(3))
    with pytest.raises(TypeError, match="^g: expected a networkx DiGraph or MultiDiGraph, got list"):
        gb.from_networkx([1, 2])
    g = nx.DiGraph()
    g.add_node(0, features=[1.0, 2.0])
    g.add_node(1)
    with pytest.raises(GraphValidationError, match="^nodes: node 1 has no 'features' attribute but node 0 has"):
        gb.from_networkx(g)
    g.nodes[1]["features"] = [1.0]
    with pytest.raises(
        GraphValidationError, match=r"^nodes: node 1 has 1 features under 'features', expected 2 \(as node 0\)"
    ):
        gb.from_networkx(g)
    with pytest.raises(
        GraphValidationError, match=r"^nodes: node 0 has 2 features under 'features', expected 3 \(the size"
    ):
        gb.from_networkx(g, node_size=3)
    g.nodes[1]["features"] = [[1.0, 2.0]]
    with pytest.raises(GraphValidationError, match=r"^nodes: node 1 has shape \(1, 2\); expected a number or a 1-d"):
        gb.from_networkx(g)
    g.nodes[1]["features"] = "ab"
    with pytest.raises(GraphValidationError, match="^nodes: node 1 has a value that is not array-like"):
        gb.from_networkx(g)
    h = nx.MultiDiGraph()
    h.add_edge(0, 1, features=[1.0])
    h.add_edge(0, 1)
    with pytest.raises(GraphValidationError, match=r"^edges: edge \(0, 1, 1\) has no 'features' attribute"):
        gb.from_networkx(h)
    with pytest.raises(GraphValidationError, match="^node_size: expected a non-negative int or None"):
        gb.from_networkx(h, node_size=-1)
    with pytest.raises(GraphValidationError, match="^dtype: expected a floating torch dtype"):
        gb.from_networkx(h, dtype=torch.int64)


@pytest.mark.parametrize("fn", ["to_networkx", "from_networkx"])
def test_networkx_missing_gives_one_line_import_error(monkeypatch, fn):
    monkeypatch.setitem(sys.modules, "networkx", None)
    with pytest.raises(ImportError, match=rf"^{fn} needs networkx \(pip install networkx\)$"):
        getattr(gb, fn)(gb.get_graph(corner_case_batch(), 0))
