"""batch / unbatch / get_graph / feature_fields / pad / unpad / from_data_dicts / to_data_dicts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import graphblocks as gb
from graphblocks import EdgeType, GraphsTuple, GraphValidationError
from graphblocks.testing import (
    assert_batch_consistent,
    assert_graphs_close,
    assert_graphs_equal,
    assert_permutation_equivariant,
    corner_case_batch,
    graphs_tuples,
    hetero_corner_case_batch,
    hetero_graphs_tuples,
    shuffle_graphs,
)

SETTINGS = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KIT_SETTINGS = settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# Fixed widths so independently drawn graphs batch together; any field may be None.
single_graphs = graphs_tuples(min_graphs=1, max_graphs=1, with_globals=None)
HETERO_TYPES = dict(node_types=["a", "b"], edge_types=[("a", "b"), ("b", "b"), ("a", "b", "alt")])
hetero_batches = hetero_graphs_tuples(**HETERO_TYPES, with_nodes=None, with_edges=None, with_globals=None)
any_batch = st.one_of(graphs_tuples(with_nodes=None, with_edges=None, with_globals=None), hetero_batches)


def same_fields(graphs):
    """Keep only the batchable lists (every graph with the same fields present)."""
    first = graphs[0]
    return [
        g
        for g in graphs
        if all((getattr(g, f) is None) == (getattr(first, f) is None) for f in ("nodes", "edges", "globals"))
    ]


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


@pytest.mark.parametrize("make", [corner_case_batch, hetero_corner_case_batch])
@pytest.mark.parametrize("ids", [[3, 0, 2, 1], [0], [0, 0], [3, 3, 1], [2, 0], []])
def test_get_graph_of_ids_is_the_batch_of_those_graphs(make, ids):
    """Graph ids in any order, with repeats and the empty graph 0: the batch of the single graphs."""
    g = make()
    selected = gb.get_graph(g, torch.tensor(ids, dtype=torch.int64))
    assert selected.num_graphs == len(ids)
    selected.validate()
    if ids:
        assert_graphs_equal(selected, gb.batch([gb.get_graph(g, i) for i in ids]))
        assert_graphs_equal(gb.get_graph(g, ids), selected)  # a list of ints is the same
    else:
        assert gb.feature_fields(selected)["globals"].shape == (0, 2)


@SETTINGS
@given(graph=any_batch, data=st.data())
def test_get_graph_of_a_permutation_is_shuffle_graphs(graph, data):
    perm = torch.tensor(data.draw(st.permutations(range(graph.num_graphs))), dtype=torch.int64)
    assert_graphs_equal(gb.get_graph(graph, perm), shuffle_graphs(graph, perm))


def test_get_graph_of_ids_errors():
    g = corner_case_batch()
    with pytest.raises(GraphValidationError, match=r"index: expected graph ids in \[0, 4\), got \[1, 4\]"):
        gb.get_graph(g, torch.tensor([1, 4]))
    with pytest.raises(GraphValidationError, match="graph ids in"):
        gb.get_graph(g, [-1])
    with pytest.raises(GraphValidationError, match="1-d integer tensor"):
        gb.get_graph(g, torch.tensor([[0, 1]]))
    with pytest.raises(GraphValidationError, match="1-d integer tensor"):
        gb.get_graph(g, torch.tensor([True, False, True, False]))
    with pytest.raises(GraphValidationError, match="0-d tensor"):
        gb.get_graph(g, torch.tensor(1))
    with pytest.raises(GraphValidationError, match="sequence of int"):
        gb.get_graph(g, [0, 1.0])


def test_feature_fields_names_and_round_trip():
    g = corner_case_batch()
    assert list(gb.feature_fields(g)) == ["nodes", "edges", "globals"]
    h = hetero_corner_case_batch()
    names = list(gb.feature_fields(h))
    assert names[0] == "nodes/a" and "edges/a->to->b" in names and names[-1] == "globals"
    doubled = gb.replace_features(h, {k: None if v is None else 2 * v for k, v in gb.feature_fields(h).items()})
    for (name, x), y in zip(gb.feature_fields(h).items(), gb.feature_fields(doubled).values()):
        assert (x is None and y is None) or torch.equal(2 * x, y), name
    assert_graphs_equal(gb.replace_features(h, {}), h)
    only_globals = gb.replace_features(g, {"globals": None})
    assert only_globals.globals is None and torch.equal(only_globals.nodes, g.nodes)
    with pytest.raises(GraphValidationError, match=r"unknown field\(s\) \['nodes/zz'\]"):
        gb.replace_features(h, {"nodes/zz": None})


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
    fewer = gb.HeteroGraphsTuple(
        nodes={"a": h.nodes["a"]}, n_node={"a": h.n_node["a"]}, edges={}, senders={}, receivers={}, n_edge={}
    )
    with pytest.raises(GraphValidationError, match="^n_node: graph 1 has node types"):
        gb.batch([h, fewer])
    aa = EdgeType("a", "a")
    only_aa = h.replace(
        edges={aa: h.edges[aa]}, senders={aa: h.senders[aa]}, receivers={aa: h.receivers[aa]}, n_edge={aa: h.n_edge[aa]}
    )
    with pytest.raises(GraphValidationError, match="^n_edge: graph 1 has edge types"):
        gb.batch([h, only_aa])


# ----------------------------------------------------------------------------- pad / unpad


@SETTINGS
@given(
    graph=graphs_tuples(with_nodes=None, with_edges=None, with_globals=None),
    extra=st.tuples(st.integers(1, 4), st.integers(0, 5), st.integers(1, 3)),
)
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
    assert_graphs_close(
        gb.unpad(gb.utils.Padded(out, padded.graph_mask, padded.node_mask, padded.edge_mask, padded.num_graphs)),
        net(graph),
    )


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
        {
            "nodes": np.ones((2, 3), dtype=np.float32),
            "edges": [[1.0], [2.0]],
            "senders": [0, 1],
            "receivers": [1, 1],
            "globals": [0.5, 1.5],
        },
        {
            "nodes": torch.zeros(1, 3),
            "edges": np.zeros((0, 1), dtype=np.float32),
            "senders": [],
            "receivers": [],
            "globals": np.array([1.0, 2.0], dtype=np.float32),
        },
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


# ----------------------------------------------------------------------------- from_data_dicts: inputs and speed path


def as_numpy(value):
    if isinstance(value, torch.Tensor):
        return value.numpy()
    if isinstance(value, dict):
        return {k: as_numpy(v) for k, v in value.items()}
    return value


def as_lists(value):
    if isinstance(value, torch.Tensor):  # an empty list has no width: keep empty arrays as numpy
        return value.tolist() if value.numel() else value.numpy()
    if isinstance(value, dict):
        return {k: as_lists(v) for k, v in value.items()}
    return value


@SETTINGS
@given(graph=any_batch, data=st.data())
def test_from_data_dicts_of_numpy_lists_and_tensors_equals_batch(graph, data):
    dicts = gb.to_data_dicts(graph)
    kinds = data.draw(
        st.lists(st.sampled_from(["numpy", "tensor", "lists"]), min_size=len(dicts), max_size=len(dicts)), label="kinds"
    )
    convert = {"numpy": as_numpy, "tensor": lambda v: v, "lists": as_lists}
    mixed = [{k: convert[kind](v) for k, v in d.items()} for d, kind in zip(dicts, kinds)]
    if graph.num_graphs == 0:
        return
    expected = gb.batch(gb.unbatch(graph))
    if any(kind == "lists" for kind in kinds):  # lists carry no dtype: features come back in the default one
        expected = expected.to(torch.get_default_dtype())
    assert_graphs_equal(gb.from_data_dicts(mixed), expected)


def test_from_data_dicts_dtypes_follow_torch_cat():
    f32, f64 = np.ones((2, 1), dtype=np.float32), np.ones((1, 1), dtype=np.float64)
    assert gb.from_data_dicts([{"nodes": f32}, {"nodes": f64}]).nodes.dtype == torch.float64
    assert gb.from_data_dicts([{"nodes": f32}, {"nodes": f32}]).nodes.dtype == torch.float32
    ints = gb.from_data_dicts([{"nodes": np.ones((2, 1), dtype=np.int32)}, {"nodes": np.ones((1, 1), dtype=np.int32)}])
    assert ints.nodes.dtype == torch.get_default_dtype()
    idx = gb.from_data_dicts([{"n_node": 3, "senders": np.array([0, 2], dtype=np.int32), "receivers": [1, 1]}] * 2)
    assert idx.senders.dtype == torch.int64 and idx.senders.tolist() == [0, 2, 3, 5]
    reversed_strides = gb.from_data_dicts([{"nodes": np.arange(6.0).reshape(3, 2)[::-1].copy()[::-1]}])
    assert reversed_strides.nodes[:, 0].tolist() == [0.0, 2.0, 4.0]
    assert gb.from_data_dicts([{"nodes": [[1.0]], "globals": 2.0}]).globals.tolist() == [[2.0]]


def test_from_data_dicts_errors_name_the_field_and_dict():
    ok = {"nodes": np.ones((2, 1), dtype=np.float32), "senders": [0], "receivers": [1]}
    a_a, a_c = ("a", "a"), ("a", "c")
    one_a = {"a": [[1.0]]}
    cases = [
        (
            [ok, {**ok, "nodes": np.ones(2, dtype=np.float32)}],
            r"^nodes: expected a 2-d array \[rows, features\], got shape \(2,\) in dicts\[1\]",
        ),
        ([ok, {**ok, "n_node": 3}], r"^nodes: expected 3 rows in dicts\[1\], got 2 rows"),
        ([ok, {**ok, "receivers": [1, 0]}], r"^receivers: expected length 1 \(n_edge\) in dicts\[1\], got 2"),
        (
            [ok, {**ok, "edges": np.ones((2, 1), dtype=np.float32)}],
            r"^senders: expected length 2 \(n_edge\) in dicts\[1\]",
        ),
        ([{**ok, "n_node": -1, "nodes": None}], r"^n_node: expected non-negative counts, got -1 in dicts\[0\]"),
        ([{**ok, "n_node": 2.0}], r"^n_node: expected one int per graph, got 2.0 in dicts\[0\]"),
        ([{**ok, "n_node": [2, 2]}], r"^n_node: expected one int per graph, got \[2, 2\]"),
        (
            [ok, {**ok, "nodes": np.ones((2, 3), dtype=np.float32)}],
            r"^nodes: expected the same feature width in every graph, got \[1, 3\]",
        ),
        ([ok, {**ok, "globals": [1.0]}], r"^globals: expected every graph to have it or none, graphs \[0\] have None"),
        ([ok, {**ok, "nodes": np.array([["a"], ["b"]], dtype=object)}], "^nodes: expected an array-like, got ndarray"),
        (
            [ok, {"nodes": one_a}],
            r"^dicts: expected all homogeneous or all heterogeneous .* dicts\[1\] is heterogeneous, dicts\[0\] homo",
        ),
        ([{"nodes": one_a, "receivers": {a_a: [0]}}], r"^receivers: expected edge types among \[\] .* in dicts\[0\]"),
        (
            [{"nodes": one_a, "senders": {a_c: [0]}, "receivers": {a_c: [0]}}],
            r"^n_edge\[a->to->c\]: expected node types among \['a'\], got 'c'",
        ),
        ([{"nodes": one_a}, {"nodes": {"b": [[1.0]]}}], r"^n_node: graph 1 has node types \['b'\], graph 0 \['a'\]"),
        ([{"nodes": one_a, "n_edge": {a_a: 0}}, {"nodes": one_a}], r"^n_edge: graph 1 has edge types \[\]"),
        (
            [{"nodes": one_a, "senders": {a_a: [0]}, "receivers": {a_a: []}}],
            r"^receivers\[a->to->a\]: expected length 1",
        ),
    ]
    for dicts, message in cases:
        with pytest.raises(GraphValidationError, match=message):
            gb.from_data_dicts(dicts)


def test_batch_offsets_edges_of_multi_graph_parts():
    g = corner_case_batch()
    both = gb.batch([g, gb.get_graph(g, slice(1, 4))])
    assert both.senders.tolist() == g.senders.tolist() + (g.senders[:] + 9).tolist()
    assert both.receivers[6:].tolist() == (g.receivers + 9).tolist()


# ----------------------------------------------------------------------------- fully_connect


def all_pairs_reference(counts_src, counts_dst, skip_self):
    """senders, receivers, n_edge of every pair per graph, by plain loops (the order fully_connect promises)."""
    senders, receivers, n_edge, off_s, off_d = [], [], [], 0, 0
    for ns, nd in zip(counts_src, counts_dst):
        pairs = [(s, r) for s in range(ns) for r in range(nd) if not (skip_self and s == r)]
        senders += [off_s + s for s, _ in pairs]
        receivers += [off_d + r for _, r in pairs]
        n_edge.append(len(pairs))
        off_s, off_d = off_s + ns, off_d + nd
    return senders, receivers, n_edge


@SETTINGS
@given(graph=graphs_tuples(min_graphs=0, with_nodes=None, with_edges=None, with_globals=None), self_loops=st.booleans())
def test_fully_connect_matches_reference(graph, self_loops):
    full = gb.fully_connect(graph, self_loops=self_loops).validate()
    s, r, n = all_pairs_reference(graph.n_node.tolist(), graph.n_node.tolist(), skip_self=not self_loops)
    assert full.senders.tolist() == s and full.receivers.tolist() == r and full.n_edge.tolist() == n
    assert full.edges is None
    assert_graphs_equal(
        full.replace(senders=graph.senders, receivers=graph.receivers, n_edge=graph.n_edge, edges=graph.edges), graph
    )  # nodes, globals, n_node unchanged
    if graph.num_graphs:
        parts = [gb.fully_connect(p, self_loops=self_loops) for p in gb.unbatch(graph)]
        assert_graphs_equal(full, gb.batch(parts))


@KIT_SETTINGS
@given(graph=hetero_graphs_tuples(with_nodes=None, with_edges=None, send_only_type=True), self_loops=st.booleans())
def test_hetero_fully_connect_matches_reference(graph, self_loops):
    full = gb.fully_connect(graph, self_loops=self_loops).validate()
    for et in graph.edge_types:
        s, r, n = all_pairs_reference(
            graph.n_node[et.src].tolist(), graph.n_node[et.dst].tolist(), skip_self=et.src == et.dst and not self_loops
        )
        assert full.senders[et].tolist() == s and full.receivers[et].tolist() == r and full.n_edge[et].tolist() == n
        assert full.edges[et] is None
    parts = [gb.fully_connect(p, self_loops=self_loops) for p in gb.unbatch(graph)]
    assert_graphs_equal(full, gb.batch(parts))


def test_fully_connect_of_corner_cases():
    full = gb.fully_connect(corner_case_batch())
    assert full.n_edge.tolist() == [0, 6, 0, 20]
    assert full.senders[:6].tolist() == [0, 0, 1, 1, 2, 2] and full.receivers[:6].tolist() == [1, 2, 0, 2, 0, 1]
    loops = gb.fully_connect(corner_case_batch(), self_loops=True)
    assert loops.n_edge.tolist() == [0, 9, 1, 25] and loops.senders[9].item() == 3 == loops.receivers[9].item()
    h = gb.fully_connect(hetero_corner_case_batch())
    assert h.n_edge[EdgeType("a", "b")].tolist() == [0, 2, 0, 6]  # a x b per graph
    assert h.n_edge[EdgeType("a", "a")].tolist() == [0, 2, 0, 6]  # a x (a - 1)
    with pytest.raises(TypeError, match="^graph: expected a GraphsTuple or a HeteroGraphsTuple, got list"):
        gb.fully_connect([corner_case_batch()])


def complete_graph_messages(graph):
    """Node outputs of one message-passing hop on fully_connect(graph): equivariant iff its edge set is right."""
    torch.manual_seed(0)
    net = gb.GraphNetwork(gb.MLP([4], 3, in_size=1 + 2 * graph.nodes.shape[1]), gb.MLP([4], 2), reducer="sum")
    return net(gb.set_zero_edge_features(gb.fully_connect(graph), 1)).nodes


def hetero_complete_graph_sums(graph):
    full = gb.fully_connect(graph)
    return tuple(
        gb.aggregate(graph.nodes[et.src][full.senders[et]], full.receivers[et], graph.num_nodes[et.dst], "sum")
        for et in graph.edge_types
    )


def test_fully_connect_passes_the_kit():
    graph = corner_case_batch()
    assert_permutation_equivariant(complete_graph_messages, graph, graphs=True)
    assert_batch_consistent(complete_graph_messages, graph)
    h = hetero_corner_case_batch()
    kinds = [("nodes", et.dst) for et in h.edge_types]
    assert_permutation_equivariant(hetero_complete_graph_sums, h, graphs=True, output_kinds=kinds)
    assert_batch_consistent(hetero_complete_graph_sums, h, output_kinds=kinds)


@KIT_SETTINGS
@given(graph=graphs_tuples(with_edges=None, with_globals=None))
def test_fully_connect_passes_the_kit_on_drawn_graphs(graph):
    assert_permutation_equivariant(complete_graph_messages, graph)
    assert_batch_consistent(complete_graph_messages, graph)


# ----------------------------------------------------------------------------- set_zero_*_features


def test_set_zero_features():
    g = corner_case_batch().replace(nodes=None, edges=None, globals=None)
    z = gb.set_zero_global_features(gb.set_zero_edge_features(gb.set_zero_node_features(g, 4), 2), 3)
    assert z.nodes.shape == (9, 4) and z.edges.shape == (6, 2) and z.globals.shape == (4, 3)
    assert not z.nodes.any() and not z.edges.any() and not z.globals.any()
    assert z.nodes.dtype == torch.get_default_dtype()
    f64 = corner_case_batch(dtype=torch.float64).replace(edges=None)
    assert gb.set_zero_edge_features(f64, 1).edges.dtype == torch.float64  # follows the other features
    assert gb.set_zero_edge_features(f64, 1, dtype=torch.float16).edges.dtype == torch.float16
    assert gb.set_zero_node_features(g, 0).nodes.shape == (9, 0)
    assert_graphs_equal(gb.set_zero_node_features(g, 4).replace(nodes=None), g)


def test_hetero_set_zero_features():
    h = hetero_corner_case_batch()
    bare = h.replace(nodes={t: None for t in h.node_types}, edges={et: None for et in h.edge_types}, globals=None)
    all_types = gb.set_zero_node_features(bare, 2)
    assert {t: tuple(x.shape) for t, x in all_types.nodes.items()} == {"a": (6, 2), "b": (3, 2), "source": (3, 2)}
    some = gb.set_zero_node_features(bare, {"b": 5})
    assert some.nodes["b"].shape == (3, 5) and some.nodes["a"] is None
    edges = gb.set_zero_edge_features(bare, {("a", "b"): 1, EdgeType("source", "a"): 3})
    assert edges.edges[EdgeType("a", "b")].shape == (2, 1) and edges.edges[EdgeType("source", "a")].shape == (5, 3)
    assert edges.edges[EdgeType("a", "a")] is None
    assert gb.set_zero_global_features(bare, 2).globals.shape == (4, 2)


def test_set_zero_features_errors():
    g = corner_case_batch()
    with pytest.raises(
        GraphValidationError,
        match=r"^nodes: set_zero_node_features sets features that are None, got a tensor of shape \[9, 3\]",
    ):
        gb.set_zero_node_features(g, 2)
    with pytest.raises(GraphValidationError, match="^edges: set_zero_edge_features sets features that are None"):
        gb.set_zero_edge_features(g, 2)
    with pytest.raises(GraphValidationError, match="^globals: set_zero_global_features sets features that are None"):
        gb.set_zero_global_features(g, 2)
    bare = g.replace(nodes=None)
    for bad in (-1, 2.0, True, None):
        with pytest.raises(GraphValidationError, match="^size: expected a non-negative int feature width"):
            gb.set_zero_node_features(bare, bad)
    with pytest.raises(GraphValidationError, match="^dtype: expected a floating torch dtype or None, got torch.int64"):
        gb.set_zero_node_features(bare, 2, dtype=torch.int64)
    with pytest.raises(TypeError, match="^graph: expected a GraphsTuple or a HeteroGraphsTuple, got dict"):
        gb.set_zero_global_features({}, 2)
    h = hetero_corner_case_batch()
    with pytest.raises(
        GraphValidationError, match=r"^nodes\['a'\]: set_zero_node_features sets features that are None"
    ):
        gb.set_zero_node_features(h, 2)
    with pytest.raises(
        GraphValidationError, match=r"^size: 'c' is not a type of the graph \(types: \['a', 'b', 'source'\]\)"
    ):
        gb.set_zero_node_features(h, {"c": 2})
    with pytest.raises(GraphValidationError, match=r"^size: b->to->a is not a type of the graph"):
        gb.set_zero_edge_features(h.replace(edges={et: None for et in h.edge_types}), {("b", "a"): 2})
    with pytest.raises(GraphValidationError, match=r"^size\[a->to->a\]: expected a non-negative int"):
        gb.set_zero_edge_features(h.replace(edges={et: None for et in h.edge_types}), {("a", "a"): -2})


def test_set_zero_features_pass_the_kit():
    def zero_nodes_then_hop(graph):
        torch.manual_seed(0)
        net = gb.GraphNetwork(gb.MLP([4], 3), gb.MLP([4], 2), reducer="sum")
        return net(gb.set_zero_node_features(graph.replace(nodes=None), 2))

    for graph in (corner_case_batch(), corner_case_batch().replace(edges=None, globals=None)):
        graph = gb.set_zero_edge_features(graph, 2) if graph.edges is None else graph
        assert_permutation_equivariant(zero_nodes_then_hop, graph, graphs=True)
        assert_batch_consistent(zero_nodes_then_hop, graph)
