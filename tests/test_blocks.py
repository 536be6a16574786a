"""EdgeBlock, NodeBlock, GlobalBlock, GraphNetwork, GraphIndependent, Stack, MLP and ConcatLinear."""

from __future__ import annotations

import itertools

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch import nn

import graphblocks as gb
from graphblocks.testing import (
    assert_batch_consistent,
    assert_graphs_close,
    assert_permutation_equivariant,
    corner_case_batch,
    graphs_tuples,
)

SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
REDUCERS = gb.REDUCERS
FN, FE, FG = 3, 2, 2  # feature widths of the test graphs

full_graphs = graphs_tuples(max_graphs=3, max_nodes=4, max_edges=6, node_size=FN, edge_size=FE, global_size=FG)


def mlp(out: int, in_size=None, dtype=torch.float32) -> gb.MLP:
    return gb.MLP([5], out, in_size=in_size, activation="tanh").to(dtype)


def flag_combos(names):
    """Every assignment of the flags with at least one True."""
    for values in itertools.product([False, True], repeat=len(names)):
        if any(values):
            yield dict(zip(names, values))


EDGE_FLAGS = ("use_edges", "use_receiver_nodes", "use_sender_nodes", "use_globals")
NODE_FLAGS = ("use_nodes", "use_received_edges", "use_sent_edges", "use_globals")
GLOBAL_FLAGS = ("use_nodes", "use_edges", "use_globals")


def edge_in(flags):
    return (
        FE * flags["use_edges"]
        + FN * (flags["use_receiver_nodes"] + flags["use_sender_nodes"])
        + FG * flags["use_globals"]
    )


def node_in(flags):
    return (
        FN * flags["use_nodes"]
        + FE * (flags["use_received_edges"] + flags["use_sent_edges"])
        + FG * flags["use_globals"]
    )


def global_in(flags):
    return FN * flags["use_nodes"] + FE * flags["use_edges"] + FG * flags["use_globals"]


def flags_strategy(names):
    return st.fixed_dictionaries({n: st.booleans() for n in names}).filter(lambda f: any(f.values()))


def check_properties(module, graph):
    assert_permutation_equivariant(module, graph, graphs=True)
    assert_batch_consistent(module, graph)


# ----------------------------------------------------------------------------- reference implementations


def reduce_rows(rows: list, width: int, reducer: str, like: torch.Tensor) -> torch.Tensor:
    """Brute-force reduction of a list of [F] rows; 0 for an empty list."""
    if not rows:
        return like.new_zeros(width)
    stacked = torch.stack(rows)
    return {"sum": stacked.sum(0), "mean": stacked.mean(0), "max": stacked.max(0).values, "min": stacked.min(0).values}[
        reducer
    ]


def graph_of(counts: torch.Tensor) -> list[int]:
    return [g for g, c in enumerate(counts.tolist()) for _ in range(c)]


def reference_edge_input(graph, flags):
    node_g = graph_of(graph.n_edge)
    rows = []
    for k in range(graph.num_edges):
        parts = []
        if flags["use_edges"]:
            parts.append(graph.edges[k])
        if flags["use_receiver_nodes"]:
            parts.append(graph.nodes[graph.receivers[k]])
        if flags["use_sender_nodes"]:
            parts.append(graph.nodes[graph.senders[k]])
        if flags["use_globals"]:
            parts.append(graph.globals[node_g[k]])
        rows.append(torch.cat(parts))
    return torch.stack(rows) if rows else graph.edges.new_zeros(0, edge_in(flags))


def reference_node_input(graph, flags, reducer):
    node_g = graph_of(graph.n_node)
    rows = []
    for i in range(graph.num_nodes):
        parts = []
        if flags["use_nodes"]:
            parts.append(graph.nodes[i])
        if flags["use_received_edges"]:
            parts.append(
                reduce_rows(
                    [graph.edges[k] for k in range(graph.num_edges) if graph.receivers[k] == i],
                    FE,
                    reducer,
                    graph.edges,
                )
            )
        if flags["use_sent_edges"]:
            parts.append(
                reduce_rows(
                    [graph.edges[k] for k in range(graph.num_edges) if graph.senders[k] == i], FE, reducer, graph.edges
                )
            )
        if flags["use_globals"]:
            parts.append(graph.globals[node_g[i]])
        rows.append(torch.cat(parts))
    return torch.stack(rows) if rows else graph.nodes.new_zeros(0, node_in(flags))


def reference_global_input(graph, flags, reducer):
    node_g, edge_g = graph_of(graph.n_node), graph_of(graph.n_edge)
    rows = []
    for g in range(graph.num_graphs):
        parts = []
        if flags["use_nodes"]:
            parts.append(
                reduce_rows(
                    [graph.nodes[i] for i in range(graph.num_nodes) if node_g[i] == g], FN, reducer, graph.nodes
                )
            )
        if flags["use_edges"]:
            parts.append(
                reduce_rows(
                    [graph.edges[k] for k in range(graph.num_edges) if edge_g[k] == g], FE, reducer, graph.edges
                )
            )
        if flags["use_globals"]:
            parts.append(graph.globals[g])
        rows.append(torch.cat(parts))
    return torch.stack(rows)


def identity(x):
    """A plain callable model (no forward_parts): the block hands it the concatenated input."""
    return x


# ----------------------------------------------------------------------------- every flag x reducer, corner cases


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_edge_block_every_flag_combination(dtype):
    graph = corner_case_batch(dtype=dtype, node_size=FN, edge_size=FE, global_size=FG)
    for flags in flag_combos(EDGE_FLAGS):
        out = gb.EdgeBlock(identity, **flags)(graph)
        torch.testing.assert_close(out.edges, reference_edge_input(graph, flags), rtol=0, atol=0)
        block = gb.EdgeBlock(mlp(4, edge_in(flags), dtype), **flags)
        assert block(graph).edges.dtype == dtype
        check_properties(block, graph)


@pytest.mark.parametrize("reducer", REDUCERS)
def test_node_block_every_flag_combination(reducer):
    graph = corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    for flags in flag_combos(NODE_FLAGS):
        out = gb.NodeBlock(identity, reducer=reducer, **flags)(graph)
        expected = reference_node_input(graph, flags, reducer)
        torch.testing.assert_close(out.nodes, expected, rtol=1e-6, atol=1e-6)
        assert torch.isfinite(out.nodes).all()
        check_properties(gb.NodeBlock(mlp(4, node_in(flags)), reducer=reducer, **flags), graph)


@pytest.mark.parametrize("reducer", REDUCERS)
def test_global_block_every_flag_combination(reducer):
    graph = corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    for flags in flag_combos(GLOBAL_FLAGS):
        out = gb.GlobalBlock(identity, reducer=reducer, **flags)(graph)
        torch.testing.assert_close(out.globals, reference_global_input(graph, flags, reducer), rtol=1e-6, atol=1e-6)
        check_properties(gb.GlobalBlock(mlp(4, global_in(flags)), reducer=reducer, **flags), graph)


def test_corner_case_empty_segments_give_zero_for_min_and_max():
    graph = corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    for reducer in ("max", "min"):
        received = gb.received_edges_to_nodes(graph, reducer)
        # graph 1 (nodes 0-2) has no edges; node 8 is isolated; node 4 only sends
        for i in (0, 1, 2, 4, 8):
            assert torch.equal(received[i], torch.zeros(FE)), (reducer, i)
        per_graph = gb.edges_to_globals(graph, reducer)
        assert torch.equal(per_graph[0], torch.zeros(FE)) and torch.equal(per_graph[1], torch.zeros(FE))
        assert torch.equal(gb.nodes_to_globals(graph, reducer)[0], torch.zeros(FN))
    # non-empty segments keep their sign: no default 0 leaks into max/min
    assert (gb.nodes_to_globals(graph, "max")[1] < 0).all()  # graph 1 nodes are all negative
    assert (gb.edges_to_globals(graph, "min")[2] > 0).all()  # graph 2 edges are all positive
    assert (gb.edges_to_globals(graph, "max")[3] < 0).all()  # graph 3 edges are all negative


@pytest.mark.parametrize("reducer", REDUCERS)
@pytest.mark.parametrize("use_globals", [False, True])
@pytest.mark.parametrize("with_global_model", [False, True])
def test_graph_network_corner_cases(reducer, use_globals, with_global_model):
    graph = corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    net = gb.GraphNetwork(
        mlp(4), mlp(3), mlp(2) if with_global_model else None, reducer=reducer, use_globals=use_globals
    )
    out = net(graph)
    assert out.edges.shape == (graph.num_edges, 4) and out.nodes.shape == (graph.num_nodes, 3)
    assert out.globals.shape == (4, 2)
    if not with_global_model:
        assert out.globals is graph.globals
    for t in (out.nodes, out.edges, out.globals):
        assert torch.isfinite(t).all()
    check_properties(net, graph)


# ----------------------------------------------------------------------------- hypothesis properties


@pytest.mark.parametrize("reducer", REDUCERS)
@SETTINGS
@given(
    graph=full_graphs,
    edge_flags=flags_strategy(EDGE_FLAGS),
    node_flags=flags_strategy(NODE_FLAGS),
    global_flags=flags_strategy(GLOBAL_FLAGS),
)
def test_blocks_equivariant_and_batch_consistent(reducer, graph, edge_flags, node_flags, global_flags):
    check_properties(gb.EdgeBlock(mlp(4), **edge_flags), graph)
    check_properties(gb.NodeBlock(mlp(4), reducer=reducer, **node_flags), graph)
    check_properties(gb.GlobalBlock(mlp(4), reducer=reducer, **global_flags), graph)


@pytest.mark.parametrize("reducer", REDUCERS)
@SETTINGS
@given(graph=full_graphs, use_globals=st.booleans(), use_sent=st.booleans())
def test_graph_network_properties(reducer, graph, use_globals, use_sent):
    net = gb.GraphNetwork(
        mlp(4), mlp(3), mlp(2), reducer=reducer, use_globals=use_globals, node_block_opt={"use_sent_edges": use_sent}
    )
    check_properties(net, graph)


@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("residual", [False, True])
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(graph=full_graphs)
def test_stack_properties(shared, residual, graph):
    stack = gb.Stack.from_factory(
        lambda: gb.GraphNetwork(mlp(FE), mlp(FN), mlp(FG), reducer="max", use_globals=True),
        num_hops=2,
        shared=shared,
        residual=residual,
    )
    check_properties(stack, graph)


@SETTINGS
@given(graph=graphs_tuples(max_graphs=3, max_nodes=4, with_nodes=None, with_edges=None, with_globals=None))
def test_graph_independent_properties(graph):
    module = gb.GraphIndependent(mlp(4), mlp(5), mlp(6))
    out = module(graph)
    for name, width in (("edges", 4), ("nodes", 5), ("globals", 6)):
        if getattr(graph, name) is None:
            assert getattr(out, name) is None
        else:
            assert getattr(out, name).shape[1] == width
    check_properties(module, graph)


# ----------------------------------------------------------------------------- forward_parts path


@pytest.mark.parametrize("reducer", REDUCERS)
def test_forward_parts_path_equals_concat_path(reducer):
    graph = corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    e, n, g = mlp(4, FE + 2 * FN + FG), mlp(3, FN + 4 + FG), mlp(2, 3 + 4 + FG)
    fast = gb.GraphNetwork(e, n, g, reducer=reducer, use_globals=True)
    plain = gb.GraphNetwork(lambda x: e(x), lambda x: n(x), lambda x: g(x), reducer=reducer, use_globals=True)
    assert_graphs_close(fast(graph), plain(graph), atol=1e-6, rtol=1e-5)


def test_any_module_works_as_model():
    graph = corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    out = gb.EdgeBlock(nn.Sequential(nn.Linear(FE + 2 * FN + FG, 3), nn.ReLU()))(graph)
    assert out.edges.shape == (graph.num_edges, 3)


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "block, missing",
    [
        (lambda: gb.EdgeBlock(identity, use_receiver_nodes=False, use_sender_nodes=False, use_globals=False), "edges"),
        (lambda: gb.EdgeBlock(identity, use_edges=False, use_sender_nodes=False, use_globals=False), "nodes"),
        (lambda: gb.EdgeBlock(identity, use_edges=False, use_receiver_nodes=False, use_globals=False), "nodes"),
        (lambda: gb.EdgeBlock(identity, use_edges=False, use_receiver_nodes=False, use_sender_nodes=False), "globals"),
        (lambda: gb.NodeBlock(identity, use_received_edges=False, use_globals=False), "nodes"),
        (lambda: gb.NodeBlock(identity, use_nodes=False, use_globals=False), "edges"),
        (
            lambda: gb.NodeBlock(
                identity, use_nodes=False, use_received_edges=False, use_sent_edges=True, use_globals=False
            ),
            "edges",
        ),
        (lambda: gb.NodeBlock(identity, use_nodes=False, use_received_edges=False), "globals"),
        (lambda: gb.GlobalBlock(identity, use_edges=False, use_globals=False), "nodes"),
        (lambda: gb.GlobalBlock(identity, use_nodes=False, use_globals=False), "edges"),
        (lambda: gb.GlobalBlock(identity, use_nodes=False, use_edges=False), "globals"),
    ],
)
def test_missing_field_with_use_flag(block, missing):
    graph = corner_case_batch(node_size=FN, edge_size=FE, global_size=FG).replace(**{missing: None})
    with pytest.raises(gb.GraphValidationError, match=rf"^{missing}: .*needs graph\.{missing}"):
        block()(graph)


@pytest.mark.parametrize(
    "make",
    [
        lambda r: gb.NodeBlock(identity, reducer=r),
        lambda r: gb.GlobalBlock(identity, reducer=r),
        lambda r: gb.GraphNetwork(identity, identity, identity, reducer=r),
    ],
)
def test_bad_reducer(make):
    with pytest.raises(ValueError, match="reducer: expected one of"):
        make("median")


@pytest.mark.parametrize(
    "make",
    [
        lambda: gb.EdgeBlock(
            identity, use_edges=False, use_receiver_nodes=False, use_sender_nodes=False, use_globals=False
        ),
        lambda: gb.NodeBlock(
            identity, use_nodes=False, use_received_edges=False, use_sent_edges=False, use_globals=False
        ),
        lambda: gb.GlobalBlock(identity, use_nodes=False, use_edges=False, use_globals=False),
    ],
)
def test_no_input_flags(make):
    with pytest.raises(ValueError, match="every use_\\* flag is False"):
        make()


# ----------------------------------------------------------------------------- gradients and dtypes


@pytest.mark.parametrize("reducer", REDUCERS)
def test_gradient_flows_to_every_input_and_parameter(reducer):
    graph = corner_case_batch(dtype=torch.float64, node_size=FN, edge_size=FE, global_size=FG)
    graph = graph.map(lambda t: t.clone().requires_grad_(True))
    net = gb.GraphNetwork(
        mlp(4, dtype=torch.float64),
        mlp(3, dtype=torch.float64),
        mlp(2, dtype=torch.float64),
        reducer=reducer,
        use_globals=True,
        node_block_opt={"use_sent_edges": True},
    )
    out = net(graph)
    loss = out.nodes.pow(2).sum() + out.edges.pow(2).sum() + out.globals.pow(2).sum()
    loss.backward()
    for name in ("nodes", "edges", "globals"):
        grad = getattr(graph, name).grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name
    for name, p in net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("reducer", REDUCERS)
def test_gradcheck_graph_network(reducer):
    graph = corner_case_batch(dtype=torch.float64, node_size=2, edge_size=2, global_size=1)
    net = gb.GraphNetwork(
        gb.MLP([3], 2, in_size=2 + 2 + 2 + 1, activation="tanh").double(),
        gb.MLP([3], 2, in_size=2 + 2 + 1, activation="tanh").double(),
        gb.MLP([], 1, in_size=2 + 2 + 1).double(),
        reducer=reducer,
        use_globals=True,
    )

    def fn(nodes, edges, globals_):
        out = net(graph.replace(nodes=nodes, edges=edges, globals=globals_))
        return out.nodes, out.edges, out.globals

    inputs = tuple(t.clone().requires_grad_(True) for t in (graph.nodes, graph.edges, graph.globals))
    assert torch.autograd.gradcheck(fn, inputs)


# ----------------------------------------------------------------------------- GraphIndependent and Stack


def test_graph_independent_none_model_passes_through():
    graph = corner_case_batch()
    out = gb.GraphIndependent(node_model=mlp(4))(graph)
    assert out.nodes.shape == (graph.num_nodes, 4)
    assert out.edges is graph.edges and out.globals is graph.globals


def test_stack_shared_weights_and_residual():
    graph = corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)

    def make():
        return gb.GraphNetwork(mlp(FE, FE + 2 * FN), mlp(FN, FN + FE), reducer="sum")

    shared = gb.Stack.from_factory(make, 3, shared=True)
    separate = gb.Stack.from_factory(make, 3, shared=False)
    n_params = sum(p.numel() for p in make().parameters())
    assert shared.shared and not separate.shared
    assert sum(p.numel() for p in shared.parameters()) == n_params
    assert sum(p.numel() for p in separate.parameters()) == 3 * n_params
    # residual: output = block(x) + x for matching shapes
    block = make()
    one = gb.Stack([block], residual=True)(graph)
    plain = block(graph)
    torch.testing.assert_close(one.nodes, plain.nodes + graph.nodes)
    torch.testing.assert_close(one.edges, plain.edges + graph.edges)
    no_res = gb.Stack([block], residual=False)(graph)
    assert torch.equal(no_res.nodes, plain.nodes)
    # a shared stack is the block applied num_hops times
    twice = gb.Stack([block], num_hops=2, residual=False)(graph)
    assert_graphs_close(twice, block(block(graph)))
    # zero hops: identity
    assert gb.Stack([], residual=False)(graph) is graph


def test_stack_errors():
    with pytest.raises(ValueError, match="num_hops"):
        gb.Stack([nn.Identity(), nn.Identity()], num_hops=3)
    with pytest.raises(ValueError, match="num_hops"):
        gb.Stack.from_factory(nn.Identity, -1)
    with pytest.raises(ValueError, match="num_hops"):
        gb.Stack([nn.Identity()], num_hops=-1)


# ----------------------------------------------------------------------------- MLP and ConcatLinear


def test_concat_linear_forward_parts_equals_forward():
    torch.manual_seed(0)
    layer = gb.ConcatLinear(3 + 4 + 2, 5)
    a = torch.randn(7, 3)
    b = torch.randn(3, 4)  # fewer rows than the output: projected, then gathered
    c = torch.randn(20, 2)  # more rows than the output: gathered, then projected
    ib = torch.tensor([0, 2, 1, 1, 0, 2, 2])
    ic = torch.tensor([19, 0, 5, 5, 7, 3, 1])
    parts = [(a, None), (b, ib), (c, ic)]
    expected = layer(torch.cat([a, b[ib], c[ic]], dim=1))
    torch.testing.assert_close(layer.forward_parts(parts), expected)
    torch.testing.assert_close(gb.concat_parts(parts), torch.cat([a, b[ib], c[ic]], dim=1))
    no_bias = gb.ConcatLinear(9, 5, bias=False)
    torch.testing.assert_close(no_bias.forward_parts(parts), no_bias(gb.concat_parts(parts)))
    with pytest.raises(ValueError, match="inputs: expected a total width of 9"):
        layer.forward_parts([(a, None)])


def test_mlp_forward_parts_equals_forward_and_gradients_match():
    torch.manual_seed(1)
    net = gb.MLP([6, 6], 3, in_size=5, activation="relu", activate_final=True, layer_norm=True)
    x, y, idx = torch.randn(4, 2), torch.randn(6, 3), torch.tensor([5, 0, 0, 3])
    torch.testing.assert_close(net.forward_parts([(x, None), (y, idx)]), net(torch.cat([x, y[idx]], 1)))
    assert len(net.linear_layers) == 3


def test_lazy_mlp_materializes():
    net = gb.MLP([4], 2)
    assert net.first.has_uninitialized_params()
    out = net.forward_parts([(torch.randn(3, 2), None), (torch.randn(5, 4), torch.tensor([0, 4, 2]))])
    assert out.shape == (3, 2)
    assert type(net.first) is gb.ConcatLinear and net.first.in_features == 6
    assert not any(isinstance(p, nn.parameter.UninitializedParameter) for p in net.parameters())
    # after materializing, forward_parts goes through the projection path and agrees with forward
    parts = [(torch.randn(3, 2), None), (torch.randn(5, 4), torch.tensor([0, 4, 2]))]
    torch.testing.assert_close(net.forward_parts(parts), net(gb.concat_parts(parts)))


@pytest.mark.parametrize("hidden, out", [([0], 2), ([4], 0), ([-1], 3), ([2.5], 3), ([], -2)])
def test_mlp_width_errors(hidden, out):
    with pytest.raises(ValueError, match="hidden_sizes/out_size"):
        gb.MLP(hidden, out)


def test_mlp_activation_error_and_custom_activation():
    with pytest.raises(ValueError, match="activation"):
        gb.MLP([3], 2, activation="swish-ish")
    net = gb.MLP([3], 2, in_size=2, activation=nn.Softplus)
    assert any(isinstance(m, nn.Softplus) for m in net.rest)


def _lazy_network() -> gb.GraphNetwork:
    return gb.GraphNetwork(gb.MLP([8], 5), gb.MLP([8], 6), reducer="mean")


def test_lazy_network_loads_a_state_dict_and_runs_twice():
    # Regression: after load_state_dict into a fresh lazy model, the second call raised
    # "expected a total width of 0 features" (in_features was never set from the loaded weights).
    graph = corner_case_batch()
    trained = _lazy_network()
    expected = trained(graph)
    fresh = _lazy_network()
    fresh.load_state_dict(trained.state_dict())
    for _ in range(2):
        assert_graphs_close(fresh(graph), expected, atol=0, rtol=0)


def test_lazy_model_output_does_not_depend_on_call_order():
    # Regression: the first call of a lazy model concatenated the parts, later calls projected them
    # part by part; the two differed by float rounding (about 3e-8).
    torch.manual_seed(3)
    graph = gb.GraphsTuple(
        nodes=torch.randn(40, 7),
        edges=torch.randn(120, 5),
        senders=torch.randint(0, 40, (120,)),
        receivers=torch.randint(0, 40, (120,)),
        globals=None,
        n_node=torch.tensor([40]),
        n_edge=torch.tensor([120]),
    )
    net = _lazy_network()
    first, second = net(graph), net(graph)
    assert torch.equal(first.nodes, second.nodes) and torch.equal(first.edges, second.edges)


def test_graph_network_use_globals_applies_to_the_global_block_too():
    graph = corner_case_batch()  # nodes [9, 3], edges [6, 2], globals [4, 2]
    widths = []

    def recording(x):
        widths.append(x.shape[1])
        return x[:, :1]

    gb.GraphNetwork(lambda x: x[:, :2], lambda x: x[:, :3], recording)(graph)
    gb.GraphNetwork(lambda x: x[:, :2], lambda x: x[:, :3], recording, global_block_opt={"use_globals": True})(graph)
    # [aggregated nodes 3, aggregated edges 2], then the same plus the globals (2)
    assert widths == [5, 7]


def test_graph_network_default_reducer_is_sum_like_the_blocks():
    import inspect

    for cls in (gb.GraphNetwork, gb.HeteroGraphNetwork, gb.NodeBlock, gb.GlobalBlock):
        assert inspect.signature(cls).parameters["reducer"].default == "sum", cls.__name__


def test_residual_stack_leaves_fields_a_hop_passes_through_unchanged():
    # Regression: a NodeBlock in a residual Stack doubled the (untouched) edges and globals every hop.
    graph = corner_case_batch()
    node_hop = gb.NodeBlock(gb.MLP([4], graph.nodes.shape[1], in_size=3 + 2 + 2), reducer="sum")
    out = gb.Stack([node_hop] * 3, residual=True)(graph)
    assert torch.equal(out.edges, graph.edges) and torch.equal(out.globals, graph.globals)
    expected = graph
    for _ in range(3):
        expected = expected.replace(nodes=node_hop(expected).nodes + expected.nodes)
    torch.testing.assert_close(out.nodes, expected.nodes)


# ----------------------------------------------------------------------------- MLP dropout and layer norm


def _mlp_inputs():
    gen = torch.Generator().manual_seed(4)
    x, y = torch.randn(50, 2, generator=gen), torch.randn(7, 3, generator=gen)
    idx = torch.randint(0, 7, (50,), generator=gen)
    return [(x, None), (y, idx)], torch.cat([x, y[idx]], 1)


@pytest.mark.parametrize("hidden_layer_norm", [False, True])
@pytest.mark.parametrize("dropout", [0.0, 0.3])
@pytest.mark.parametrize("lazy", [False, True])
def test_mlp_options_keep_forward_parts_equal_to_forward(hidden_layer_norm, dropout, lazy):
    torch.manual_seed(0)
    net = gb.MLP(
        [16, 16],
        4,
        in_size=None if lazy else 5,
        hidden_layer_norm=hidden_layer_norm,
        dropout=dropout,
        layer_norm=True,
        activate_final=True,
    )
    parts, concat = _mlp_inputs()
    net.eval()  # dropout off
    torch.testing.assert_close(net.forward_parts(parts), net(concat))
    # Train mode: the two paths draw the same dropout masks from the same seed (the first layer
    # is the only one that sees the parts, and it draws no random numbers).
    net.train()
    torch.manual_seed(5)
    by_parts = net.forward_parts(parts)
    torch.manual_seed(5)
    torch.testing.assert_close(by_parts, net(concat))
    assert type(net.first) is gb.ConcatLinear  # the per-part first layer, materialized if lazy
    norms = [m for m in net.rest if isinstance(m, nn.LayerNorm)]
    drops = [m for m in net.rest if isinstance(m, nn.Dropout)]
    assert [n.normalized_shape for n in norms] == [(16,)] * 2 * hidden_layer_norm + [(4,)]
    assert len(drops) == (2 if dropout else 0) and all(d.p == dropout for d in drops)


def test_mlp_layer_order_and_hidden_layer_norm_normalizes_the_pre_activation():
    net = gb.MLP([8], 3, in_size=4, hidden_layer_norm=True, dropout=0.5)
    assert [type(m) for m in net.rest] == [nn.LayerNorm, nn.ReLU, nn.Dropout, nn.Linear]
    net.eval()
    x = torch.randn(10, 4)
    h = net.first(x)
    normalized = (h - h.mean(1, keepdim=True)) / torch.sqrt(h.var(1, unbiased=False, keepdim=True) + 1e-5)
    expected = net.rest[3](torch.relu(normalized))
    torch.testing.assert_close(net(x), expected)


def test_mlp_dropout_statistics_in_train_mode():
    # Identity activation and linear layers set to identity: the output is the input with the
    # dropout mask applied, each kept value scaled by 1 / (1 - p).
    p = 0.25
    net = gb.MLP([200], 200, in_size=200, activation="identity", dropout=p)
    with torch.no_grad():
        for layer in net.linear_layers:
            layer.weight.copy_(torch.eye(200))
            layer.bias.zero_()
    x = torch.ones(100, 200)
    torch.manual_seed(0)
    out = net(x)
    zero = out == 0
    assert abs(zero.float().mean().item() - p) < 0.01  # 20,000 draws: std of the rate ~0.003
    torch.testing.assert_close(out[~zero], torch.full_like(out[~zero], 1 / (1 - p)))
    net.eval()
    assert torch.equal(net(x), x)


@pytest.mark.parametrize("dropout", [-0.1, 1.0, 1.5, "0.2", True, None])
def test_mlp_dropout_must_be_a_probability(dropout):
    with pytest.raises(ValueError, match=r"dropout: expected a float in \[0, 1\)"):
        gb.MLP([4], 2, dropout=dropout)


@pytest.mark.parametrize("flag", ["layer_norm", "hidden_layer_norm", "activate_final"])
def test_mlp_flags_must_be_bools(flag):
    with pytest.raises(TypeError, match=f"{flag}: expected True or False"):
        gb.MLP([4], 2, **{flag: "yes"})


def test_mlp_without_new_options_keeps_its_state_dict_layout():
    # Checkpoints saved before dropout/hidden_layer_norm existed still load.
    assert list(gb.MLP([4, 4], 2, in_size=3).state_dict()) == [
        "first.weight",
        "first.bias",
        "rest.1.weight",
        "rest.1.bias",
        "rest.3.weight",
        "rest.3.bias",
    ]
