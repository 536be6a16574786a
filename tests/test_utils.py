"""batch / unbatch / get_graph / pad / unpad / from_data_dicts / to_data_dicts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import graphblocks as gb
from graphblocks import EdgeType, GraphsTuple, GraphValidationError
from graphblocks.testing import (
    assert_graphs_close,
    assert_graphs_equal,
    corner_case_batch,
    graphs_tuples,
    hetero_corner_case_batch,
    hetero_graphs_tuples,
)

SETTINGS = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# Fixed widths so independently drawn graphs batch together; any field may be None.
single_graphs = graphs_tuples(min_graphs=1, max_graphs=1, with_globals=None)
HETERO_TYPES = dict(node_types=["a", "b"], edge_types=[("a", "b"), ("b", "b"), ("a", "b", "alt")])
hetero_batches = hetero_graphs_tuples(**HETERO_TYPES, with_nodes=None, with_edges=None, with_globals=None)
any_batch = st.one_of(graphs_tuples(with_nodes=None, with_edges=None, with_globals=None), hetero_batches)



def same_fields(graphs):
    """Keep only the batchable lists (every graph with the same fields present)."""
    first = graphs[0]
    return [g for g in graphs if all((getattr(g, f) is None) == (getattr(first, f) is None)
                                     for f in ("nodes", "edges", "globals"))]


# ----------------------------------------------------------------------------- batch / unbatch / get_graph


@SETTINGS
@given(graphs=st.lists(single_graphs, min_size=1, max_size=4))
def test_unbatch_batch_round_trip(graphs):
    graphs = same_fields(graphs)
    batched = gb.batch(graphs)
    batched.validate()
    assert batched.num_graphs == len(graphs)
    parts = gb.unbatch(batched)
    assert len(parts) == len(graphs)
    for part, g in zip(parts, graphs):
        assert_graphs_equal(part, g)
    assert_graphs_equal(gb.batch(parts), batched)


@SETTINGS
@given(graph=any_batch)
def test_batch_unbatch_round_trip_of_batches(graph):
    parts = gb.unbatch(graph)
    assert len(parts) == graph.num_graphs
    for part in parts:
        assert part.num_graphs == 1
        part.validate()
    assert_graphs_equal(gb.batch(parts), graph)
    # batching batches: [g, g] unbatches into the graphs of g twice
    twice = gb.unbatch(gb.batch([graph, graph]))
    for a, b in zip(twice, parts + parts):
        assert_graphs_equal(a, b)


@SETTINGS
@given(graph=any_batch, data=st.data())
def test_get_graph_slices(graph, data):
    G = graph.num_graphs
    a = data.draw(st.integers(0, G), label="start")
    b = data.draw(st.integers(a, G), label="stop")
    sliced = gb.get_graph(graph, slice(a, b))
    assert sliced.num_graphs == b - a
    sliced.validate()
    parts = gb.unbatch(graph)
    if b > a:
        assert_graphs_equal(sliced, gb.batch(parts[a:b]))
    i = data.draw(st.integers(-G, G - 1), label="index")
    assert_graphs_equal(gb.get_graph(graph, i), parts[i])
    assert_graphs_equal(gb.get_graph(graph, slice(None)), graph)


def test_get_graph_errors():
    g = corner_case_batch()
    with pytest.raises(GraphValidationError, match="index: expected a graph index in"):
        gb.get_graph(g, 4)
    with pytest.raises(GraphValidationError, match="index: expected a graph index in"):
        gb.get_graph(g, -5)
    with pytest.raises(GraphValidationError, match="index: expected a slice with step 1"):
        gb.get_graph(g, slice(0, 4, 2))
    with pytest.raises(GraphValidationError, match="index: expected an int or a slice"):
        gb.get_graph(g, 1.0)
    with pytest.raises(GraphValidationError, match="index: expected an int or a slice"):
        gb.get_graph(g, True)
    assert gb.get_graph(g, slice(3, 1)).num_graphs == 0


def test_get_graph_of_corner_cases():
    g = corner_case_batch()
    empty, no_edges, loop, rich = gb.unbatch(g)
    assert empty.num_nodes == 0 and empty.num_edges == 0 and empty.globals.shape == (1, 2)
    assert no_edges.num_nodes == 3 and no_edges.num_edges == 0
    assert loop.senders.tolist() == [0] and loop.receivers.tolist() == [0]
    assert rich.senders.tolist() == [0, 0, 1, 2, 3] and rich.receivers.tolist() == [1, 1, 2, 1, 3]
    h = gb.unbatch(hetero_corner_case_batch())
    assert h[2].senders[EdgeType("source", "a")].tolist() == [0, 0]
    assert h[3].receivers[EdgeType("a", "b")].tolist() == [0, 0]


def test_batch_errors():
    g = corner_case_batch()
    with pytest.raises(GraphValidationError, match="graphs: expected at least one"):
        gb.batch([])
    with pytest.raises(GraphValidationError, match="graphs: expected all GraphsTuple or all HeteroGraphsTuple"):
        gb.batch([g, gb.from_homogeneous(g)])
    with pytest.raises(GraphValidationError, match="^globals: expected every graph to have it or none"):
        gb.batch([g, g.replace(globals=None)])
    with pytest.raises(GraphValidationError, match="^nodes: expected the same feature width"):
        gb.batch([g, g.replace(nodes=torch.zeros(g.num_nodes, 7))])
    h = hetero_corner_case_batch()
    fewer = gb.HeteroGraphsTuple(nodes={"a": h.nodes["a"]}, n_node={"a": h.n_node["a"]}, edges={}, senders={},
                                 receivers={}, n_edge={})
    with pytest.raises(GraphValidationError, match="^n_node: graph 1 has node types"):
        gb.batch([h, fewer])
    aa = EdgeType("a", "a")
    only_aa = h.replace(edges={aa: h.edges[aa]}, senders={aa: h.senders[aa]}, receivers={aa: h.receivers[aa]},
                        n_edge={aa: h.n_edge[aa]})
    with pytest.raises(GraphValidationError, match="^n_edge: graph 1 has edge types"):
        gb.batch([h, only_aa])


# ----------------------------------------------------------------------------- pad / unpad


@SETTINGS
@given(graph=graphs_tuples(with_nodes=None, with_edges=None, with_globals=None),
       extra=st.tuples(st.integers(1, 4), st.integers(0, 5), st.integers(1, 3)))
def test_pad_unpad_round_trip(graph, extra):
    extra_nodes, extra_edges, extra_graphs = extra
    target_nodes, target_edges = graph.num_nodes + extra_nodes, graph.num_edges + extra_edges
    padded = gb.pad(graph, target_nodes, target_edges, graph.num_graphs + extra_graphs)
    p = padded.graph.validate()
    assert (p.num_nodes, p.num_edges, p.num_graphs) == (target_nodes, target_edges, graph.num_graphs + extra_graphs)
    assert padded.num_graphs == graph.num_graphs
    assert padded.node_mask.tolist() == [True] * graph.num_nodes + [False] * extra_nodes
    assert padded.edge_mask.tolist() == [True] * graph.num_edges + [False] * extra_edges
    assert padded.graph_mask.tolist() == [True] * graph.num_graphs + [False] * extra_graphs
    if p.nodes is not None:
        assert torch.equal(p.nodes[~padded.node_mask], torch.zeros(extra_nodes, p.nodes.shape[1]))
    assert_graphs_equal(gb.unpad(padded), graph)


@pytest.mark.parametrize("reducer", gb.REDUCERS)
def test_padding_does_not_change_real_outputs(reducer):
    graph = corner_case_batch()
    net = gb.GraphNetwork(gb.MLP([4], 2), gb.MLP([4], 3), gb.MLP([4], 2), reducer=reducer, use_globals=True)
    padded = gb.pad(graph, graph.num_nodes + 3, graph.num_edges + 4, graph.num_graphs + 2)
    out = net(padded.graph)
    assert_graphs_close(gb.unpad(gb.utils.Padded(out, padded.graph_mask, padded.node_mask, padded.edge_mask,
                                                 padded.num_graphs)), net(graph))


@SETTINGS
@given(graph=hetero_batches, extra=st.integers(1, 3))
def test_hetero_pad_unpad_round_trip(graph, extra):
    nodes = {t: n + extra for t, n in graph.num_nodes.items()}
    edges = {et: n + extra for et, n in graph.num_edges.items()}
    padded = gb.pad(graph, nodes, edges)
    p = padded.graph.validate()
    assert p.num_graphs == graph.num_graphs + 1
    assert p.num_nodes == nodes and p.num_edges == edges
    for t in graph.node_types:
        assert int(padded.node_mask[t].sum()) == graph.num_nodes[t]
    for et in graph.edge_types:
        assert int(padded.edge_mask[et].sum()) == graph.num_edges[et]
    assert_graphs_equal(gb.unpad(padded), graph)


def test_pad_errors():
    g = corner_case_batch()
    with pytest.raises(GraphValidationError, match="^num_nodes: padding target 3 is smaller"):
        gb.pad(g, 3, 10)
    with pytest.raises(GraphValidationError, match="^num_edges: padding target 1 is smaller"):
        gb.pad(g, 20, 1)
    with pytest.raises(GraphValidationError, match="^num_graphs: expected more than the 4 real graphs"):
        gb.pad(g, 20, 20, 4)
    with pytest.raises(GraphValidationError, match="^num_nodes: padding edges need at least one padding node"):
        gb.pad(g, g.num_nodes, g.num_edges + 1)
    with pytest.raises(GraphValidationError, match="num_nodes/num_edges: expected ints"):
        gb.pad(g, {"a": 3}, 4)
    h = hetero_corner_case_batch()
    with pytest.raises(GraphValidationError, match="num_nodes: expected a target for exactly the types"):
        gb.pad(h, {"a": 10}, {et: 10 for et in h.edge_types})
    with pytest.raises(GraphValidationError, match="padding edges of .* need a padding node"):
        gb.pad(h, dict(h.num_nodes), {et: n + 1 for et, n in h.num_edges.items()})
    with pytest.raises(GraphValidationError, match="expected mappings"):
        gb.pad(h, 10, 10)


# ----------------------------------------------------------------------------- data dicts


@SETTINGS
@given(graph=any_batch)
def test_data_dicts_round_trip(graph):
    dicts = gb.to_data_dicts(graph)
    assert len(dicts) == graph.num_graphs
    assert_graphs_equal(gb.from_data_dicts(dicts), graph)


def test_from_data_dicts_homogeneous_inputs():
    dicts = [
        {"nodes": np.ones((2, 3), dtype=np.float32), "edges": [[1.0], [2.0]], "senders": [0, 1], "receivers": [1, 1],
         "globals": [0.5, 1.5]},
        {"nodes": torch.zeros(1, 3), "edges": np.zeros((0, 1), dtype=np.float32), "senders": [], "receivers": [],
         "globals": np.array([1.0, 2.0], dtype=np.float32)},
    ]
    g = gb.from_data_dicts(dicts).validate()
    assert isinstance(g, GraphsTuple)
    assert g.n_node.tolist() == [2, 1] and g.n_edge.tolist() == [2, 0]
    assert g.globals.shape == (2, 2) and g.senders.tolist() == [0, 1]
    ints = gb.from_data_dicts([{"nodes": [[1, 2]], "n_edge": 0}])
    assert ints.nodes.dtype == torch.get_default_dtype()
    no_features = gb.from_data_dicts([{"n_node": 3, "senders": [0, 2], "receivers": [1, 1]}])
    assert no_features.nodes is None and no_features.num_nodes == 3 and no_features.num_edges == 2
    with pytest.raises(GraphValidationError, match="dicts: expected at least one graph dict"):
        gb.from_data_dicts([])
    with pytest.raises(GraphValidationError, match=r"dicts\[0\]: unknown key\(s\) \['node'\]"):
        gb.from_data_dicts([{"node": [[1.0]]}])
    with pytest.raises(GraphValidationError, match="^n_node: give it"):
        gb.from_data_dicts([{"senders": [0], "receivers": [0]}])


def test_from_data_dicts_hetero_inputs():
    d = {
        "nodes": {"a": np.ones((2, 2), dtype=np.float32), "b": None},
        "n_node": {"b": 3},
        "senders": {("a", "b"): [0, 1]},
        "receivers": {("a", "b"): [2, 2]},
    }
    h = gb.from_data_dicts([d, d]).validate()
    assert isinstance(h, gb.HeteroGraphsTuple)
    assert h.num_nodes == {"a": 4, "b": 6} and h.num_edges == {EdgeType("a", "b"): 4}
    assert h.receivers[EdgeType("a", "b")].tolist() == [2, 2, 5, 5]
    assert h.edges.get(EdgeType("a", "b")) is None
    with pytest.raises(GraphValidationError, match=r"^n_node\['b'\]: give it"):
        gb.from_data_dicts([{"nodes": {"a": [[1.0]], "b": None}}])
