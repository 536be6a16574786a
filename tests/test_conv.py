"""GraphConv: linear messages aggregated before the node update, and its O(N) complete-graph path."""

from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from torch import nn

import graphblocks as gb
from graphblocks.testing import (
    assert_batch_consistent,
    assert_permutation_equivariant,
    corner_case_batch,
    graphs_tuples,
)

SETTINGS = settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FN, FE, FG = 3, 2, 2


def conv(reducer="mean", use_edges=True, use_globals=True, with_global_model=True):
    torch.manual_seed(0)
    node_in = 2 * FN + (FE if use_edges else 0) + (FG if use_globals else 0)
    node_model = gb.MLP([6], 4, in_size=node_in, activation="tanh")
    global_model = gb.MLP([5], 3, activation="tanh") if with_global_model else None
    return gb.GraphConv(node_model, global_model, reducer=reducer, use_edges=use_edges, use_globals=use_globals)


def complete_batch(graphs=3, n=5, seed=0, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    base = gb.GraphsTuple(
        nodes=torch.randn(graphs * n, FN, generator=gen, dtype=dtype),
        edges=None,
        senders=torch.zeros(0, dtype=torch.int64),
        receivers=torch.zeros(0, dtype=torch.int64),
        globals=torch.randn(graphs, FG, generator=gen, dtype=dtype),
        n_node=torch.full((graphs,), n),
        n_edge=torch.zeros(graphs, dtype=torch.int64),
    )
    full = gb.fully_connect(base)
    return full.replace(edges=torch.randn(full.num_edges, FE, generator=gen, dtype=dtype))


@pytest.mark.parametrize("reducer", ["sum", "mean"])
def test_graph_conv_is_permutation_equivariant_and_batch_consistent_on_corner_cases(reducer):
    module = conv(reducer).double()
    graph = corner_case_batch(dtype=torch.float64)
    assert_permutation_equivariant(module, graph, graphs=True)
    assert_batch_consistent(module, graph)


@pytest.mark.parametrize("reducer", ["sum", "mean"])
def test_graph_conv_on_drawn_graphs(reducer):
    module = conv(reducer, use_globals=False, with_global_model=False)

    @SETTINGS
    @given(graphs_tuples(max_graphs=3, max_nodes=4, max_edges=6, node_size=FN, edge_size=FE, with_edges=True))
    def check(graph):
        assert_permutation_equivariant(module, graph, graphs=True)
        assert_batch_consistent(module, graph)

    check()


@pytest.mark.parametrize("reducer", ["sum", "mean"])
def test_graph_conv_equals_per_edge_linear_messages(reducer):
    # The definition: m_k = W_s v_s + W_e e_k on every edge, aggregated, then W_v v + a + b.
    graph = corner_case_batch(dtype=torch.float64)
    linear = nn.Linear(2 * FN + FE, 4).double()
    module = gb.GraphConv(linear, reducer=reducer, use_globals=False)
    w_v, w_s, w_e = linear.weight.split([FN, FN, FE], dim=1)
    messages = graph.nodes[graph.senders] @ w_s.T + graph.edges @ w_e.T
    received = gb.aggregate(messages, graph.receivers, graph.num_nodes, reducer)
    expected = graph.nodes @ w_v.T + received + linear.bias
    out = module(graph)
    torch.testing.assert_close(out.nodes, expected)
    assert out.edges is graph.edges and out.globals is graph.globals  # passed through


@pytest.mark.parametrize("reducer", ["sum", "mean"])
def test_complete_graph_path_equals_the_generic_path_with_gradients(reducer):
    graph = complete_batch()
    assert gb.complete_graph_size(graph) == 5
    module = conv(reducer).double()

    def run(fast):
        nodes = graph.nodes.clone().requires_grad_(True)
        with gb.fast_paths(fast):
            g = graph.replace(nodes=nodes)
            out = module(g)
        (out.nodes.square().sum() + out.globals.sum()).backward()
        return out.nodes, out.globals, nodes.grad

    for fast, generic in zip(run(True), run(False)):
        torch.testing.assert_close(fast, generic)


def test_complete_graph_size_detects_only_complete_batches():
    graph = complete_batch(graphs=2, n=4)
    assert gb.complete_graph_size(graph) == 4
    with gb.fast_paths(False):
        assert gb.complete_graph_size(complete_batch(graphs=2, n=4)) is None
    # the same pairs in another order (the same in every graph): still complete
    m = graph.num_edges // 2
    order = torch.randperm(m, generator=torch.Generator().manual_seed(0))
    order = torch.cat([order, order + m])
    shuffled = graph.replace(senders=graph.senders[order], receivers=graph.receivers[order], edges=graph.edges[order])
    assert gb.complete_graph_size(shuffled) == 4
    # one pair repeated in place of another, or a self loop in place of a pair (in both graphs): not complete
    duplicated = graph.receivers.clone()
    duplicated[[0, m]] = graph.receivers[[1, m + 1]]
    assert gb.complete_graph_size(graph.replace(receivers=duplicated)) is None
    looped = graph.senders.clone()
    looped[[0, m]] = graph.receivers[[0, m]]
    assert gb.complete_graph_size(graph.replace(senders=looped)) is None
    # a single node per graph has no edges
    assert gb.complete_graph_size(corner_case_batch()) is None


def test_graph_conv_without_edges_and_globals_matches_pyg_graph_conv_form():
    # node_model = Linear on [v, mean v_j]: W_1 v_i + W_2 mean_j v_j (PyG GraphConv with aggr="mean")
    graph = complete_batch(graphs=2, n=3)
    linear = nn.Linear(2 * FN, 4).double()
    out = gb.GraphConv(linear, reducer="mean", use_edges=False)(graph)
    w_1, w_2 = linear.weight.split([FN, FN], dim=1)
    per_graph = graph.nodes.reshape(2, 3, FN)
    others = (per_graph.sum(1, keepdim=True) - per_graph).reshape(-1, FN) / 2
    torch.testing.assert_close(out.nodes, graph.nodes @ w_1.T + others @ w_2.T + linear.bias)


@pytest.mark.parametrize("reducer", ["max", "min", lambda v, i, n: v])
def test_graph_conv_rejects_reducers_that_do_not_commute_with_a_linear_message(reducer):
    with pytest.raises(ValueError, match="reducer: GraphConv needs one of"):
        gb.GraphConv(nn.Linear(4, 4), reducer=reducer)


def test_graph_conv_names_a_missing_field():
    graph = corner_case_batch().replace(edges=None)
    with pytest.raises(gb.GraphValidationError, match="edges"):
        conv(use_globals=False)(graph)


def test_compiled_code_keeps_the_complete_graph_path():
    # Unlike the blocks' fusions, the O(N) path changes the algorithm: it stays on while compiling.
    graph = complete_batch()
    module = conv("mean").double()
    expected = module(graph)  # eager: detects and caches the complete-graph size

    def traced_ops() -> set[str]:
        ops: set[str] = set()

        def backend(gm, example_inputs):
            ops.update(str(n.target) for n in gm.graph.nodes if n.op in ("call_function", "call_method"))
            return gm.forward

        torch._dynamo.reset()
        got = torch.compile(module, backend=backend, fullgraph=True)(graph)
        torch.testing.assert_close(got.nodes, expected.nodes)  # other aggregations compile generic: rounding
        return ops

    # the complete path's (S_g - v_i): a subtraction the generic path (a gather and a scatter) has not
    assert "<built-in function sub>" in traced_ops()
    with gb.fast_paths(False):
        assert "<built-in function sub>" not in traced_ops()
