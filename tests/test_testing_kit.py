"""graphblocks.testing: strategies, permutations, assertions and corner cases."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch import nn

import graphblocks as gb
import graphblocks.testing as kit
from graphblocks import EdgeType
from graphblocks.testing import (
    assert_batch_consistent,
    assert_graphs_close,
    assert_graphs_equal,
    assert_permutation_equivariant,
    corner_case_batch,
    graphs_tuples,
    hetero_corner_case_batch,
    hetero_graphs_tuples,
    permute_edges,
    permute_nodes,
    random_edge_permutation,
    random_graph_permutation,
    random_node_permutation,
    shuffle_graphs,
)

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def graph_network(reducer="max"):
    return gb.GraphNetwork(gb.MLP([6], 4), gb.MLP([6], 3), gb.MLP([6], 2), reducer=reducer, use_globals=True)


def hetero_network(graph, reducer="sum"):
    return gb.HeteroGraphNetwork(
        {et: gb.MLP([4], 2) for et in graph.edge_types},
        {t: gb.MLP([4], 3) for t in graph.node_types},
        gb.MLP([4], 2),
        reducer=reducer,
    )


def edge_multiset(graph):
    """Edges as a sorted list of (sender features, receiver features, edge features): label-free."""
    rows = []
    for k in range(graph.num_edges):
        rows.append(
            tuple(
                graph.nodes[graph.senders[k]].tolist()
                + graph.nodes[graph.receivers[k]].tolist()
                + graph.edges[k].tolist()
            )
        )
    return sorted(rows)


# ----------------------------------------------------------------------------- public API


def test_public_names():
    for name in kit.__all__:
        assert getattr(kit, name) is not None, name
    assert {
        "graphs_tuples",
        "hetero_graphs_tuples",
        "permute_nodes",
        "permute_edges",
        "shuffle_graphs",
        "assert_permutation_equivariant",
        "assert_graphs_close",
        "assert_graphs_equal",
        "corner_case_batch",
        "hetero_corner_case_batch",
    } <= set(kit.__all__)
    assert "testing" not in gb.__all__
    with pytest.raises(AttributeError):
        kit.no_such_name  # noqa: B018


def test_kit_imports_without_hypothesis():
    code = (
        "import sys; sys.modules['hypothesis'] = None\n"
        "import graphblocks.testing as t\n"
        "from graphblocks.testing import *\n"
        "g = t.corner_case_batch(); t.assert_graphs_equal(g, g)\n"
        "try:\n    t.graphs_tuples()\nexcept ImportError as e:\n    print('ImportError', e)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "ImportError graphblocks.testing.graphs_tuples needs the hypothesis package" in result.stdout


# ----------------------------------------------------------------------------- strategies


@SETTINGS
@given(
    graph=graphs_tuples(
        min_graphs=0,
        max_graphs=4,
        min_nodes=0,
        max_nodes=4,
        max_edges=5,
        node_size=st.integers(0, 3),
        with_nodes=None,
        with_edges=None,
        with_globals=None,
        dtype=st.sampled_from([torch.float32, torch.float64]),
    )
)
def test_graphs_tuples_are_valid_and_in_bounds(graph):
    graph.validate()
    assert 0 <= graph.num_graphs <= 4
    assert all(0 <= n <= 4 for n in graph.n_node.tolist())
    assert all(e <= 5 for e in graph.n_edge.tolist())
    assert all(e == 0 for n, e in zip(graph.n_node.tolist(), graph.n_edge.tolist()) if n == 0)
    for name in ("nodes", "edges", "globals"):
        t = getattr(graph, name)
        assert t is None or t.dtype in (torch.float32, torch.float64)
    if graph.nodes is not None:
        assert graph.nodes.shape[1] <= 3


@SETTINGS
@given(graph=graphs_tuples(max_nodes=3, min_edges=2, max_edges=9, self_loops=False, multi_edges=False))
def test_graphs_tuples_without_self_loops_or_multi_edges(graph):
    pairs = list(zip(graph.senders.tolist(), graph.receivers.tolist()))
    assert all(s != r for s, r in pairs)
    assert len(set(pairs)) == len(pairs)
    for n, e in zip(graph.n_node.tolist(), graph.n_edge.tolist()):
        assert e <= n * (n - 1) and e >= min(2, n * (n - 1))


def test_graphs_tuples_options():
    seen = {"self_loop": False, "multi_edge": False, "empty_graph": False, "isolated": False}

    @settings(max_examples=60, deadline=None)
    @given(
        graph=graphs_tuples(
            max_nodes=3,
            max_edges=6,
            with_globals=False,
            node_size=1,
            edge_size=4,
            dtype=torch.float64,
            elements=st.floats(-1, 1),
        )
    )
    def run(graph):
        assert graph.globals is None and graph.nodes.shape[1] == 1 and graph.edges.shape[1] == 4
        assert graph.nodes.dtype == torch.float64
        assert graph.nodes.abs().max().item() <= 1 if graph.num_nodes else True
        pairs = list(zip(graph.senders.tolist(), graph.receivers.tolist()))
        seen["self_loop"] |= any(s == r for s, r in pairs)
        seen["multi_edge"] |= len(set(pairs)) < len(pairs)
        seen["empty_graph"] |= 0 in graph.n_node.tolist()
        degree = torch.zeros(graph.num_nodes)
        degree.index_add_(0, graph.senders, torch.ones(graph.num_edges))
        degree.index_add_(0, graph.receivers, torch.ones(graph.num_edges))
        seen["isolated"] |= bool((degree == 0).any())

    run()
    assert all(seen.values()), seen


@SETTINGS
@given(
    graph=graphs_tuples(node_size=4, edge_size=None, global_size=None),
    hetero=hetero_graphs_tuples(node_size=None, edge_size=2, global_size=None),
)
def test_width_none_means_absent(graph, hetero):
    assert graph.edges is None and graph.globals is None and graph.nodes.shape[1] == 4
    assert all(hetero.nodes[t] is None for t in hetero.node_types) and hetero.globals is None
    assert all(hetero.edges[et].shape[1] == 2 for et in hetero.edge_types)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"min_graphs": 3, "max_graphs": 2}, "min_graphs/max_graphs"),
        ({"min_nodes": -1}, "min_nodes/max_nodes"),
        ({"node_size": -2}, "node_size"),
        ({"edge_size": {"a": 2}}, "edge_size"),
        ({"with_globals": "maybe"}, "with_globals"),
        ({"dtype": torch.int64}, "dtype"),
    ],
)
def test_graphs_tuples_argument_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        graphs_tuples(**kwargs)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"edge_types": [("a", "b")]}, "give node_types too"),
        ({"node_types": ["a"], "edge_types": [("a", "b")]}, "joins a node type not in node_types"),
        ({"node_types": ["a", "a"]}, "node_types: expected distinct"),
        ({"node_types": ["send_only"], "send_only_type": True}, "rename it"),
        ({"max_node_types": 0}, "max_node_types"),
        ({"min_edge_types": 3, "max_edge_types": 1}, "min_edge_types/max_edge_types"),
    ],
)
def test_hetero_graphs_tuples_argument_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        hetero_graphs_tuples(**kwargs)


@SETTINGS
@given(
    graph=hetero_graphs_tuples(
        send_only_type=True, max_node_types=3, node_size=st.integers(1, 3), with_edges=None, dtype=torch.float64
    )
)
def test_hetero_graphs_tuples_send_only_and_drawn_types(graph):
    graph.validate()
    assert "send_only" in graph.node_types
    assert any(et.src == "send_only" for et in graph.edge_types)
    assert all(et.dst != "send_only" for et in graph.edge_types)
    for t in graph.node_types:
        assert graph.nodes[t].dtype == torch.float64 and graph.n_node[t].shape == (graph.num_graphs,)


@SETTINGS
@given(
    graph=hetero_graphs_tuples(
        node_types=["x", "y"],
        edge_types=[("x", "y"), ("y", "y", "r")],
        node_size={"x": 1, "y": 4},
        edge_size={("x", "y"): 2, ("y", "y", "r"): 5},
        self_loops=False,
        multi_edges=False,
        with_globals=False,
    )
)
def test_hetero_graphs_tuples_given_types(graph):
    assert graph.node_types == ("x", "y")
    assert graph.edge_types == (EdgeType("x", "y"), EdgeType("y", "y", "r"))
    assert graph.nodes["x"].shape[1] == 1 and graph.nodes["y"].shape[1] == 4
    assert graph.edges[EdgeType("y", "y", "r")].shape[1] == 5 and graph.globals is None
    yy = EdgeType("y", "y", "r")
    pairs = list(zip(graph.senders[yy].tolist(), graph.receivers[yy].tolist()))
    assert all(s != r for s, r in pairs) and len(set(pairs)) == len(pairs)


# ----------------------------------------------------------------------------- permutations


@SETTINGS
@given(graph=graphs_tuples(max_graphs=3), seed=st.integers(0, 1000))
def test_permutations_round_trip_and_keep_the_graphs(graph, seed):
    gen = torch.Generator().manual_seed(seed)
    p = random_node_permutation(graph, gen)
    assert torch.equal(graph.node_graph_index()[p], graph.node_graph_index())  # within graphs
    permuted = permute_nodes(graph, p).validate()
    assert torch.equal(permuted.nodes, graph.nodes[p])
    assert edge_multiset(permuted) == edge_multiset(graph)  # the same graph, relabelled
    assert_graphs_equal(permute_nodes(permuted, torch.argsort(p)), graph)
    q = random_edge_permutation(graph, gen)
    by_edges = permute_edges(graph, q).validate()
    assert torch.equal(by_edges.edges, graph.edges[q]) and edge_multiset(by_edges) == edge_multiset(graph)
    assert_graphs_equal(permute_edges(by_edges, torch.argsort(q)), graph)
    r = random_graph_permutation(graph, gen)
    shuffled = shuffle_graphs(graph, r).validate()
    for i, j in enumerate(r.tolist()):
        assert_graphs_equal(gb.get_graph(shuffled, i), gb.get_graph(graph, j))
    assert_graphs_equal(shuffle_graphs(shuffled, torch.argsort(r)), graph)
    # generators and None
    assert_graphs_equal(
        permute_nodes(graph, torch.Generator().manual_seed(seed)),
        permute_nodes(graph, torch.Generator().manual_seed(seed)),
    )
    permute_nodes(graph).validate()
    shuffle_graphs(graph).validate()


@SETTINGS
@given(graph=hetero_graphs_tuples(send_only_type=True), seed=st.integers(0, 1000))
def test_hetero_permutations_round_trip(graph, seed):
    gen = torch.Generator().manual_seed(seed)
    p = random_node_permutation(graph, gen)
    assert set(p) == set(graph.node_types)
    permuted = permute_nodes(graph, p).validate()
    assert_graphs_equal(permute_nodes(permuted, {t: torch.argsort(v) for t, v in p.items()}), graph)
    q = random_edge_permutation(graph, gen)
    assert_graphs_equal(permute_edges(permute_edges(graph, q), {et: torch.argsort(v) for et, v in q.items()}), graph)
    r = random_graph_permutation(graph, gen)
    shuffled = shuffle_graphs(graph, r).validate()
    for i, j in enumerate(r.tolist()):
        assert_graphs_equal(gb.get_graph(shuffled, i), gb.get_graph(graph, j))
    # a partial mapping leaves the other types alone
    t0 = graph.node_types[0]
    partial = permute_nodes(graph, {t0: p[t0]})
    for t in graph.node_types[1:]:
        assert torch.equal(partial.nodes[t], graph.nodes[t])


def test_bad_permutations():
    g = corner_case_batch()  # n_node [0, 3, 1, 5]
    with pytest.raises(ValueError, match="keep rows inside their own graph"):
        permute_nodes(g, torch.tensor([3, 1, 2, 0, 4, 5, 6, 7, 8]))  # node 3 (graph 2) into graph 1
    with pytest.raises(ValueError, match="expected a permutation of"):
        permute_nodes(g, torch.tensor([0, 0, 2, 3, 4, 5, 6, 7, 8]))
    with pytest.raises(ValueError, match=r"shape \[9\]"):
        permute_nodes(g, torch.arange(8))
    with pytest.raises(ValueError, match="keep rows inside their own graph"):
        permute_edges(g, torch.tensor([1, 0, 2, 3, 4, 5]))
    with pytest.raises(ValueError, match=r"shape \[4\]"):
        shuffle_graphs(g, torch.arange(3))
    h = hetero_corner_case_batch()
    with pytest.raises(ValueError, match="unknown type"):
        permute_nodes(h, {"zzz": torch.arange(1)})
    with pytest.raises(ValueError, match="expected a mapping per type"):
        permute_nodes(h, torch.arange(6))


# ----------------------------------------------------------------------------- assert_permutation_equivariant


class PositionalNodes(nn.Module):
    """Adds the row number to the node features: not equivariant."""

    def forward(self, graph):
        return graph.replace(nodes=graph.nodes + torch.arange(graph.num_nodes, dtype=graph.nodes.dtype)[:, None])


class FirstNodeGlobals(nn.Module):
    """Globals from the first node of each graph: depends on node order."""

    def forward(self, graph):
        first = torch.cumsum(graph.n_node, 0) - graph.n_node
        rows = graph.nodes[first.clamp(max=graph.num_nodes - 1)]
        return graph.replace(globals=torch.where((graph.n_node > 0)[:, None], rows[:, :1], 0.0))


class PositionalEdges(nn.Module):
    def forward(self, graph):
        return graph.replace(edges=graph.edges * torch.arange(1, graph.num_edges + 1, dtype=graph.edges.dtype)[:, None])


class MixesGraphs(nn.Module):
    """Subtracts the batch mean: equivariant within graphs, but graphs are not independent."""

    def forward(self, graph):
        return graph.replace(nodes=graph.nodes - graph.nodes.mean(0, keepdim=True))


def test_fails_on_position_dependent_nodes():
    with pytest.raises(AssertionError) as info:
        assert_permutation_equivariant(PositionalNodes(), corner_case_batch(), seed=3)
    message = str(info.value)
    assert "PositionalNodes is not permutation equivariant" in message
    assert "a random node permutation within each graph (seed 3" in message
    assert "output nodes:" in message and "max abs difference" in message and "is in graph" in message
    assert "edge permutation" not in message  # it is equivariant to edge permutations


def test_fails_on_order_dependent_globals():
    with pytest.raises(AssertionError, match=r"(?s)node permutation.*output globals: .* elements differ"):
        assert_permutation_equivariant(FirstNodeGlobals(), corner_case_batch())


def test_fails_on_position_dependent_edges():
    with pytest.raises(AssertionError, match=r"(?s)edge permutation.*output edges: .*max abs difference"):
        assert_permutation_equivariant(PositionalEdges(), corner_case_batch())


def test_fails_on_hetero_module_and_names_the_type():
    class Bad(nn.Module):
        def forward(self, graph):
            x = graph.nodes["source"]
            return graph.replace(nodes={**graph.nodes, "source": x + torch.arange(x.shape[0])[:, None]})

    with pytest.raises(AssertionError, match=r"output nodes\['source'\]: .* elements differ"):
        assert_permutation_equivariant(Bad(), hetero_corner_case_batch())


def test_tensor_outputs():
    graph = corner_case_batch()
    net = graph_network()
    assert_permutation_equivariant(lambda g: net(g).nodes, graph)
    assert_permutation_equivariant(lambda g: (net(g).nodes, net(g).globals), graph, output_kinds=["nodes", "globals"])
    assert_permutation_equivariant(lambda g: net(g).edges, graph, output_kinds="edges")
    with pytest.raises(AssertionError, match=r"output \(nodes\): .* elements differ"):
        assert_permutation_equivariant(lambda g: PositionalNodes()(g).nodes, graph)
    with pytest.raises(AssertionError, match=r"output\[1\] \(globals\)"):
        assert_permutation_equivariant(
            lambda g: (net(g).nodes, FirstNodeGlobals()(g).globals), graph, output_kinds=["nodes", "globals"]
        )
    with pytest.raises(ValueError, match="expected 9 rows"):
        assert_permutation_equivariant(lambda g: net(g).edges, graph)  # edges read as nodes
    with pytest.raises(ValueError, match="output_kinds: expected one of"):
        assert_permutation_equivariant(lambda g: net(g).nodes, graph, output_kinds="vertices")
    with pytest.raises(ValueError, match="one kind per output"):
        assert_permutation_equivariant(lambda g: (net(g).nodes,), graph, output_kinds="nodes")
    h = hetero_corner_case_batch()
    hn = hetero_network(h)
    assert_permutation_equivariant(lambda g: hn(g).nodes["a"], h, output_kinds=("nodes", "a"))
    assert_permutation_equivariant(
        lambda g: (hn(g).edges[EdgeType("a", "b")], hn(g).globals),
        h,
        output_kinds=[("edges", ("a", "b")), "globals"],
        graphs=True,
    )
    with pytest.raises(ValueError, match="pass output_kinds"):
        assert_permutation_equivariant(lambda g: hn(g).nodes["a"], h)


@pytest.mark.parametrize("reducer", gb.REDUCERS)
def test_passes_on_real_blocks(reducer):
    assert_permutation_equivariant(graph_network(reducer), corner_case_batch(), graphs=True, trials=3)
    h = hetero_corner_case_batch()
    assert_permutation_equivariant(hetero_network(h, reducer), h, graphs=True, trials=3)


def test_float64_default_tolerance_is_tight():
    graph = corner_case_batch(dtype=torch.float64)

    class Tiny(nn.Module):
        def forward(self, g):
            return g.replace(nodes=g.nodes + 1e-5 * torch.arange(g.num_nodes, dtype=g.nodes.dtype)[:, None])

    with pytest.raises(AssertionError):
        assert_permutation_equivariant(Tiny(), graph)  # float64: atol 1e-10, rtol 1e-7
    assert_permutation_equivariant(Tiny(), graph, atol=1e-3)
    assert kit.default_tolerances(torch.float32) == (1e-5, 1e-4)


def test_assert_batch_consistent():
    graph = corner_case_batch()
    assert_batch_consistent(graph_network(), graph)
    with pytest.raises(AssertionError, match=r"(?s)MixesGraphs on the batch differs.*output nodes: .*in graph"):
        assert_batch_consistent(MixesGraphs(), graph)
    assert_permutation_equivariant(MixesGraphs(), graph)  # within-graph permutations cannot see it
    with pytest.raises(AssertionError, match="reordering of the graphs"):
        assert_permutation_equivariant(PositionalNodes(), graph, nodes=False, edges=False, graphs=True)


# ----------------------------------------------------------------------------- assert_graphs_close / equal


def test_assert_graphs_close_messages():
    g = corner_case_batch()
    assert_graphs_close(g, g.map(lambda t: t + 1e-7))
    nodes = g.nodes.clone()
    nodes[5, 1] += 0.5
    bumped = g.replace(nodes=nodes)
    with pytest.raises(AssertionError) as info:
        assert_graphs_close(bumped, g, msg="after step 3")
    message = str(info.value)
    assert message.startswith("after step 3: graphs differ:")
    assert "nodes: 1 of 27 elements differ" in message and "max abs difference 0.5 at [5, 1]" in message
    assert "(row 5 is in graph 3)" in message
    with pytest.raises(AssertionError, match="globals: actual is None, expected a tensor of shape"):
        assert_graphs_close(g.replace(globals=None), g)
    with pytest.raises(AssertionError, match=r"edges: actual has shape \(6, 3\), expected shape \(6, 2\)"):
        assert_graphs_close(g.replace(edges=torch.zeros(6, 3)), g)
    with pytest.raises(AssertionError, match="nodes: actual has dtype torch.float64"):
        assert_graphs_close(g.to(torch.float64), g)
    assert_graphs_close(g.to(torch.float64), g, check_dtype=False)
    with pytest.raises(AssertionError, match=r"receivers: 1 of 6 values differ; first at \[1\]"):
        assert_graphs_close(g.replace(receivers=torch.tensor([3, 4, 5, 6, 5, 7])), g)
    with pytest.raises(AssertionError, match="container: actual is a HeteroGraphsTuple"):
        assert_graphs_close(gb.from_homogeneous(g), g)
    nan = torch.zeros(4, 2)
    nan[3, 1] = float("nan")
    with pytest.raises(AssertionError, match="actual has 1 NaN where expected has none"):
        assert_graphs_close(g.replace(globals=nan), g.replace(globals=torch.zeros(4, 2)))


def test_assert_graphs_equal_and_hetero_messages():
    h = hetero_corner_case_batch()
    assert_graphs_equal(h, h.to(torch.float32))
    b = h.nodes["b"].clone()
    b[2, 0] = 9.0
    with pytest.raises(AssertionError, match=r"nodes\['b'\]: 1 of 9 elements differ \(exact\).*at \[2, 0\]"):
        assert_graphs_equal(h.replace(nodes={**h.nodes, "b": b}), h)
    with pytest.raises(AssertionError, match="edge types: actual"):
        aa = EdgeType("a", "a")
        assert_graphs_equal(
            h.replace(
                edges={aa: h.edges[aa]},
                senders={aa: h.senders[aa]},
                receivers={aa: h.receivers[aa]},
                n_edge={aa: h.n_edge[aa]},
            ),
            h,
        )
    g = corner_case_batch()
    with pytest.raises(AssertionError, match="nodes: 27 of 27 elements differ"):
        assert_graphs_equal(g.map(lambda t: t + 1e-3), g)
    nan = g.replace(globals=torch.full((4, 2), float("nan")))
    assert_graphs_equal(nan, nan)  # NaN at the same place counts as equal here


# ----------------------------------------------------------------------------- corner cases


def test_corner_case_batches():
    g = corner_case_batch(dtype=torch.float64, node_size=4, edge_size=1, global_size=3)
    assert g.nodes.shape == (9, 4) and g.edges.shape == (6, 1) and g.globals.shape == (4, 3)
    assert g.nodes.dtype == torch.float64
    assert_graphs_equal(corner_case_batch(), corner_case_batch())  # deterministic
    h = hetero_corner_case_batch(node_size=2, edge_size=5)
    assert h.node_types == ("a", "b", "source")
    assert h.edge_types == kit.HETERO_CORNER_EDGE_TYPES
    assert h.num_edges[EdgeType("b", "b")] == 0
    assert all(h.nodes[t].shape[1] == 2 for t in h.node_types)
    assert all(h.edges[et].shape[1] == 5 for et in h.edge_types)
