"""Regular-layout fast paths: the detection, and equality with the generic path (values and gradients)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch import nn

import graphblocks as gb
from graphblocks.testing import (
    assert_batch_consistent,
    assert_permutation_equivariant,
    corner_case_batch,
    graphs_tuples,
    hetero_corner_case_batch,
)

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
REDUCERS = gb.REDUCERS
ET = gb.EdgeType("a", "a")
BA = gb.EdgeType("b", "a")


def regular_graph(
    num_graphs: int, nodes: int, k: int, seed: int = 0, dtype=torch.float64, integer_features: bool = False
) -> gb.GraphsTuple:
    """Every node receives ``k`` edges from random senders of its graph; edges sorted by receiver."""
    gen = torch.Generator().manual_seed(seed)
    receivers = torch.arange(num_graphs * nodes).repeat_interleave(k)
    first = (receivers // nodes) * nodes
    senders = first + torch.randint(0, nodes, receivers.shape, generator=gen)

    def features(rows: int, width: int) -> torch.Tensor:
        if integer_features:  # ties for max/min
            return torch.randint(-2, 3, (rows, width), generator=gen).to(dtype)
        return torch.randn(rows, width, generator=gen, dtype=dtype)

    return gb.GraphsTuple(
        nodes=features(num_graphs * nodes, 3),
        edges=features(receivers.shape[0], 2),
        senders=senders,
        receivers=receivers,
        globals=features(num_graphs, 2),
        n_node=torch.full((num_graphs,), nodes),
        n_edge=torch.full((num_graphs,), nodes * k),
    )


def permuted_edges(graph: gb.GraphsTuple, seed: int = 0) -> gb.GraphsTuple:
    # Edges must stay graph after graph: shuffle within each graph by sorting on (graph, random key).
    key = graph.edge_graph_index().double() + torch.rand(graph.num_edges, generator=torch.Generator().manual_seed(seed))
    perm = torch.argsort(key)
    return graph.replace(edges=graph.edges[perm], senders=graph.senders[perm], receivers=graph.receivers[perm])


def network(graph: gb.GraphsTuple, reducer: str, seed: int = 0) -> gb.GraphNetwork:
    torch.manual_seed(seed)
    fn, fe, fg = graph.nodes.shape[1], graph.edges.shape[1], graph.globals.shape[1]
    net = gb.GraphNetwork(
        gb.MLP([8], 4, in_size=fe + 2 * fn + fg),
        gb.MLP([8], 5, in_size=fn + 4 + 4 + fg),
        gb.MLP([8], 3, in_size=5 + 4 + fg),
        reducer=reducer,
        use_globals=True,
        node_block_opt={"use_sent_edges": True},
    )
    return net.to(graph.nodes.dtype)


def run_with_grads(module, graph: gb.GraphsTuple, fast: bool):
    """Outputs and the gradients of a fixed scalar wrt the input features and the parameters."""
    inputs = [
        graph.nodes.detach().requires_grad_(),
        graph.edges.detach().requires_grad_(),
        graph.globals.detach().requires_grad_(),
    ]
    fresh = graph.replace(nodes=inputs[0], edges=inputs[1], globals=inputs[2])
    module.zero_grad()
    with gb.fast_paths(fast):
        out = module(fresh)
    weights = [torch.linspace(-1, 1, t.numel(), dtype=t.dtype).view_as(t) for t in (out.nodes, out.edges, out.globals)]
    loss = sum((w * t).sum() for w, t in zip(weights, (out.nodes, out.edges, out.globals)))
    loss.backward()
    grads = [t.grad for t in inputs] + [p.grad.clone() for p in module.parameters()]
    return out, grads


def assert_same_as_generic(module, graph: gb.GraphsTuple) -> None:
    fast_out, fast_grads = run_with_grads(module, graph, fast=True)
    slow_out, slow_grads = run_with_grads(module, graph, fast=False)
    for field in ("nodes", "edges", "globals"):
        torch.testing.assert_close(getattr(fast_out, field), getattr(slow_out, field), msg=field)
    for i, (a, b) in enumerate(zip(fast_grads, slow_grads)):
        torch.testing.assert_close(a, b, msg=f"gradient {i}")


def layouts(graph) -> dict:
    return {k[1]: v for k, v in graph._cache.items() if isinstance(k, tuple) and k[0] == "repeat_count"}


# ----------------------------------------------------------------------------- detection


@pytest.mark.parametrize("segments, k", [(1, 1), (1, 4), (3, 1), (4, 3)])
def test_repeat_count_finds_regular_sorted_index(segments, k):
    assert gb.repeat_count(torch.arange(segments).repeat_interleave(k), segments) == k


@pytest.mark.parametrize(
    "index, segments",
    [
        ([0, 1, 0, 1], 2),  # the right counts, not sorted
        ([1, 1, 0, 0], 2),  # sorted the wrong way
        ([0, 0, 0, 1], 2),  # sorted, unequal counts
        ([0, 0, 2, 2], 3),  # a segment without rows
        ([0, 0, 1, 1], 3),  # too few segments covered, length not a multiple
        ([0, 1, 2], 2),  # an index out of range
        ([], 2),  # no rows
        ([], 0),  # no segments
    ],
)
def test_repeat_count_rejects_everything_else(index, segments):
    assert gb.repeat_count(torch.tensor(index, dtype=torch.int64), segments) is None


@SETTINGS
@given(segments=st.integers(0, 5), index=st.lists(st.integers(0, 5), max_size=15))
def test_repeat_count_matches_definition(segments, index):
    rows = len(index)
    k = rows // segments if segments and rows % segments == 0 else 0
    expected = k if k >= 1 and index == [s for s in range(segments) for _ in range(k)] else None
    assert gb.repeat_count(torch.tensor(index, dtype=torch.int64), segments) == expected


def test_layout_is_detected_once_and_shared_by_replace():
    graph = regular_graph(3, 4, 2)
    net = network(graph, "sum")
    net(graph)
    assert layouts(graph) == {"receivers": 2, "senders": None, "edge_graph": 8, "node_graph": 4}
    calls = []
    original = gb.layout.repeat_count
    gb.layout.repeat_count = lambda *a: calls.append(a) or original(*a)
    try:
        net(graph.replace(nodes=graph.nodes + 1))
    finally:
        gb.layout.repeat_count = original
    assert calls == []  # the hop after the first, and every hop of a Stack, reuse the cached layout


def test_fast_paths_switch():
    assert gb.fast_paths_enabled()
    with gb.fast_paths(False):
        assert not gb.fast_paths_enabled()
        graph = regular_graph(2, 3, 2)
        network(graph, "sum")(graph)
        assert layouts(graph) == {}  # nothing detected while off
    assert gb.fast_paths_enabled()
    with pytest.raises(TypeError, match="enabled"):
        gb.set_fast_paths("yes")


# ----------------------------------------------------------------------------- equality with the generic path


@pytest.mark.parametrize("reducer", REDUCERS)
def test_regular_graph_equals_generic_path(reducer):
    graph = regular_graph(3, 4, 3)
    assert_same_as_generic(network(graph, reducer), graph)
    assert layouts(graph)["receivers"] == 3  # the fast path was taken


@pytest.mark.parametrize("reducer", ["max", "min", "mean"])
def test_ties_share_the_gradient_as_in_the_generic_path(reducer):
    graph = regular_graph(2, 3, 4, integer_features=True)
    net = gb.NodeBlock(lambda x: x, use_nodes=False, use_globals=False, reducer=reducer)
    edges_fast = graph.edges.detach().requires_grad_()
    edges_slow = graph.edges.detach().requires_grad_()
    weights = torch.linspace(-1, 2, graph.num_nodes * 2, dtype=torch.float64).view(-1, 2)
    with gb.fast_paths(True):
        (weights * net(graph.replace(edges=edges_fast)).nodes).sum().backward()
    with gb.fast_paths(False):
        (weights * net(graph.replace(edges=edges_slow)).nodes).sum().backward()
    torch.testing.assert_close(edges_fast.grad, edges_slow.grad)


@pytest.mark.parametrize("reduce, extreme", [("max", 0.0), ("min", 0.0), ("max", -3.0)])
def test_generic_extremes_pass_the_whole_gradient_to_their_ties(reduce, extreme):
    # Regression: the generic max/min started from zeros, and scatter_reduce's backward counted
    # that start as one more tie where the extreme was exactly 0 (two rows got 1/3 each, not 1/2).
    other = extreme - 1.0 if reduce == "max" else extreme + 1.0
    values = torch.tensor([[extreme], [extreme], [other], [5.0]], dtype=torch.float64, requires_grad=True)
    index = torch.tensor([0, 0, 0, 2])
    out = gb.aggregate(values, index, 3, reduce)
    assert out[1].item() == 0.0  # an empty segment still gives 0
    out.sum().backward()
    assert values.grad.flatten().tolist() == [0.5, 0.5, 0.0, 1.0]


@pytest.mark.parametrize("reducer", REDUCERS)
def test_unsorted_and_irregular_graphs_take_the_generic_path(reducer):
    unsorted = permuted_edges(regular_graph(3, 4, 3))
    assert gb.repeat_count(unsorted.receivers, unsorted.num_nodes) is None
    irregular = corner_case_batch(dtype=torch.float64)
    for graph in (unsorted, irregular):
        assert_same_as_generic(network(graph, reducer), graph)
        assert layouts(graph)["receivers"] is None


def test_unsorted_edges_give_the_permuted_result():
    graph = regular_graph(3, 4, 3)
    net = network(graph, "mean")
    key = graph.edge_graph_index().double() + torch.rand(graph.num_edges, generator=torch.Generator().manual_seed(1))
    perm = torch.argsort(key)  # a shuffle within each graph
    shuffled = graph.replace(edges=graph.edges[perm], senders=graph.senders[perm], receivers=graph.receivers[perm])
    out, out_shuffled = net(graph), net(shuffled)  # fast path, then generic path
    assert layouts(graph)["receivers"] == 3 and layouts(shuffled)["receivers"] is None
    torch.testing.assert_close(out_shuffled.edges, out.edges[perm])
    torch.testing.assert_close(out_shuffled.nodes, out.nodes)
    torch.testing.assert_close(out_shuffled.globals, out.globals)


def test_sorted_but_irregular_receivers_take_the_generic_path():
    graph = regular_graph(2, 3, 2)
    # Node 0 of each graph gets one more edge, node 1 one fewer: sorted, degrees 3, 1, 2.
    receivers = graph.receivers.clone()
    receivers[2::6] -= 1
    graph = graph.replace(receivers=receivers)
    assert bool((receivers[1:] >= receivers[:-1]).all())
    assert_same_as_generic(network(graph, "sum"), graph)
    assert layouts(graph)["receivers"] is None


def test_plain_models_and_forward_parts_without_the_flag_get_tensor_indices():
    graph = regular_graph(2, 3, 2)
    seen = []

    class PartsModel(nn.Module):
        def __init__(self):
            super().__init__()
            self.linear = nn.Linear(2 + 3 + 3 + 2, 4, dtype=torch.float64)

        def forward_parts(self, parts):
            seen.extend(type(index) for _, index in parts)
            return self.linear(gb.concat_parts(parts))

    linear = nn.Linear(10, 4, dtype=torch.float64)
    parts_model = PartsModel()
    parts_model.linear.load_state_dict(linear.state_dict())
    for model in (linear, lambda x: linear(x), parts_model):
        block = gb.EdgeBlock(model)
        with gb.fast_paths(False):
            expected = block(graph).edges
        torch.testing.assert_close(block(graph).edges, expected)
    assert layouts(graph)["receivers"] == 2
    assert set(seen) <= {torch.Tensor, type(None)}


def test_concat_linear_repeat_parts_equal_the_concatenation():
    gen = torch.Generator().manual_seed(0)
    nodes, edges, glob = (torch.randn(r, w, generator=gen, dtype=torch.float64) for r, w in ((4, 3), (12, 2), (2, 5)))
    receivers = gb.RepeatIndex(torch.arange(4).repeat_interleave(3), 3)
    graph_of_edge = gb.RepeatIndex(torch.arange(2).repeat_interleave(6), 6)
    senders = torch.randint(0, 4, (12,), generator=gen)
    for bias in (True, False):
        layer = gb.ConcatLinear(13, 6, bias=bias).double()
        for parts in (
            [(edges, None), (nodes, receivers), (nodes, senders), (glob, graph_of_edge)],
            [(nodes, receivers), (glob, graph_of_edge), (nodes, senders)],
            [(nodes, receivers), (nodes, receivers), (glob, graph_of_edge), (nodes[:, :2], receivers)],
        ):
            width = sum(v.shape[1] for v, _ in parts)
            layer = gb.ConcatLinear(width, 6, bias=bias).double()
            torch.testing.assert_close(layer.forward_parts(parts), layer(gb.concat_parts(parts)))
            plain = [(v, i.index if isinstance(i, gb.RepeatIndex) else i) for v, i in parts]
            torch.testing.assert_close(gb.concat_parts(parts), gb.concat_parts(plain))


@pytest.mark.parametrize("reducer", REDUCERS)
def test_aggregate_repeated_equals_aggregate(reducer):
    values = torch.randn(12, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    for times in (1, 2, 3, 12):
        index = torch.arange(12 // times).repeat_interleave(times)
        torch.testing.assert_close(
            gb.aggregate_repeated(values, times, reducer), gb.aggregate(values, index, 12 // times, reducer)
        )


def test_aggregate_repeated_errors():
    values = torch.zeros(6, 2)
    with pytest.raises(gb.AggregationError, match="times"):
        gb.aggregate_repeated(values, 4, "sum")
    with pytest.raises(gb.AggregationError, match="times"):
        gb.aggregate_repeated(values, 0, "sum")
    with pytest.raises(gb.AggregationError, match="reduce"):
        gb.aggregate_repeated(values, 2, "median")
    with pytest.raises(gb.AggregationError, match="reduce"):
        gb.aggregate_repeated(values, 2, lambda v, i, n: v)


def test_user_reducer_callable_takes_the_generic_path():
    graph = regular_graph(2, 3, 2)
    calls = []

    def my_sum(values, index, num_segments):
        calls.append(index)
        return torch.zeros(num_segments, values.shape[1], dtype=values.dtype).index_add_(0, index, values)

    out = gb.NodeBlock(lambda x: x, use_nodes=False, use_globals=False, reducer=my_sum)(graph)
    assert len(calls) == 1
    torch.testing.assert_close(out.nodes, gb.aggregate_repeated(graph.edges, 2, "sum"))


# ----------------------------------------------------------------------------- testing kit


@pytest.mark.parametrize("reducer", REDUCERS)
def test_kit_on_regular_graphs(reducer):
    # The kit's node and edge permutations unsort the edges: the permuted graph takes the generic
    # path and must agree with the fast path on the original.
    graph = regular_graph(3, 4, 2)
    net = network(graph, reducer)
    assert_permutation_equivariant(net, graph, trials=2)
    assert_batch_consistent(net, graph)
    assert layouts(graph)["receivers"] == 2


@pytest.mark.parametrize("reducer", REDUCERS)
def test_kit_on_corner_cases(reducer):
    graph = corner_case_batch(dtype=torch.float64)
    net = network(graph, reducer)
    assert_permutation_equivariant(net, graph, graphs=True)
    assert_batch_consistent(net, graph)


@st.composite
def regular_graphs(draw):
    graph = regular_graph(
        draw(st.integers(1, 3)), draw(st.integers(1, 4)), draw(st.integers(1, 3)), seed=draw(st.integers(0, 1000))
    )
    return graph


@SETTINGS
@given(graph=regular_graphs(), reducer=st.sampled_from(REDUCERS))
def test_drawn_regular_graphs(graph, reducer):
    net = network(graph, reducer)
    assert_same_as_generic(net, graph)
    assert_permutation_equivariant(net, graph)
    assert_batch_consistent(net, graph)


@SETTINGS
@given(
    graph=graphs_tuples(dtype=torch.float64, with_nodes=True, with_edges=True, with_globals=True),
    reducer=st.sampled_from(REDUCERS),
)
def test_drawn_graphs(graph, reducer):
    net = network(graph, reducer)
    assert_same_as_generic(net, graph)
    assert_permutation_equivariant(net, graph)
    assert_batch_consistent(net, graph)


# ----------------------------------------------------------------------------- hetero


def regular_hetero(seed: int = 0) -> gb.HeteroGraphsTuple:
    """Two graphs of 3 ``a`` and 2 ``b`` nodes; each ``a`` receives 2 ``a->a`` and 1 ``b->a`` edge, sorted."""
    gen = torch.Generator().manual_seed(seed)
    aa_recv = torch.arange(6).repeat_interleave(2)
    ba_recv = torch.arange(6)
    return gb.HeteroGraphsTuple(
        nodes={
            "a": torch.randn(6, 3, generator=gen, dtype=torch.float64),
            "b": torch.randn(4, 3, generator=gen, dtype=torch.float64),
        },
        n_node={"a": torch.tensor([3, 3]), "b": torch.tensor([2, 2])},
        edges={
            ET: torch.randn(12, 2, generator=gen, dtype=torch.float64),
            BA: torch.randn(6, 2, generator=gen, dtype=torch.float64),
        },
        senders={
            ET: (aa_recv // 3) * 3 + torch.randint(0, 3, (12,), generator=gen),
            BA: (ba_recv // 3) * 2 + torch.randint(0, 2, (6,), generator=gen),
        },
        receivers={ET: aa_recv, BA: ba_recv},
        n_edge={ET: torch.tensor([6, 6]), BA: torch.tensor([3, 3])},
        globals=torch.randn(2, 2, generator=gen, dtype=torch.float64),
    )


def hetero_network(reducer: str) -> gb.HeteroGraphNetwork:
    torch.manual_seed(0)
    net = gb.HeteroGraphNetwork(
        {ET: gb.MLP([8], 2, in_size=2 + 3 + 3 + 2), BA: gb.MLP([8], 2, in_size=2 + 3 + 3 + 2)},
        {"a": gb.MLP([8], 3, in_size=3 + 2 + 2 + 2)},
        gb.MLP([8], 2, in_size=3 + 3 + 2 + 2 + 2),
        reducer=reducer,
        type_combine="concat",
        use_globals=True,
    )
    return net.double()


@pytest.mark.parametrize("reducer", REDUCERS)
def test_hetero_regular_graph_equals_generic_path(reducer):
    graph = regular_hetero()
    net = hetero_network(reducer)
    with gb.fast_paths(True):
        fast = net(graph)
    with gb.fast_paths(False):
        slow = net(graph)
    assert layouts(graph)[("receivers", ET)] == 2 and layouts(graph)[("receivers", BA)] == 1
    gb.testing.assert_graphs_close(fast, slow)
    assert_permutation_equivariant(net, graph)
    assert_batch_consistent(net, graph)


def test_hetero_gradients_equal_generic_path():
    graph = regular_hetero()
    net = hetero_network("mean")
    grads = []
    for fast in (True, False):
        nodes = {t: x.detach().requires_grad_() for t, x in graph.nodes.items()}
        net.zero_grad()
        with gb.fast_paths(fast):
            out = net(graph.replace(nodes=nodes))
        (out.nodes["a"].sum() * 2 + out.edges[ET].pow(2).sum() + out.globals.sum()).backward()
        grads.append([nodes["a"].grad, nodes["b"].grad] + [p.grad.clone() for p in net.parameters()])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b)


def test_hetero_kit_on_corner_cases():
    graph = hetero_corner_case_batch()
    widths = {t: graph.nodes[t].shape[1] for t in graph.node_types}
    fe = {et: graph.edges[et].shape[1] for et in graph.edge_types}
    torch.manual_seed(0)
    received = {t: sum(fe[et] for et in graph.edge_types if et.dst == t) for t in graph.node_types}
    net = gb.HeteroGraphNetwork(
        {et: gb.MLP([4], fe[et], in_size=fe[et] + widths[et.dst] + widths[et.src]) for et in graph.edge_types},
        {t: gb.MLP([4], widths[t], in_size=widths[t] + received[t]) for t in graph.node_types},
        reducer="max",
    )
    assert_permutation_equivariant(net, graph)
    assert_batch_consistent(net, graph)


# ----------------------------------------------------------------------------- torch.compile


def _traced_ops(fn, *args) -> set[str]:
    """The ATen-level targets of the graph dynamo captures for ``fn(*args)`` (fullgraph: no breaks)."""
    ops: set[str] = set()

    def backend(gm, example_inputs):
        ops.update(str(node.target) for node in gm.graph.nodes if node.op in ("call_function", "call_method"))
        return gm.forward

    torch._dynamo.reset()
    torch.compile(fn, backend=backend, fullgraph=True)(*args)
    return ops


@pytest.mark.parametrize("threads", [1, 2])
def test_compiled_code_takes_the_generic_path_on_one_thread_by_default(threads):
    # The fast paths are eager hand fusions that inductor fuses worse on one thread; with more threads its
    # scatters are atomic adds and the fast paths (fewer scatters) compile faster (layout module docstring).
    block = gb.NodeBlock(lambda x: x, use_nodes=False, use_globals=False, reducer="sum")

    def run(graph):
        return block(graph).nodes

    graph = regular_graph(2, 3, 2)
    expected = run(graph)  # eager: detects and caches the layout
    assert layouts(graph) != {}
    saved = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        scatters = any("index_add" in op for op in _traced_ops(run, graph))
        torch._dynamo.reset()
        got = torch.compile(run, backend="eager", fullgraph=True)(graph)
    finally:
        torch.set_num_threads(saved)
    assert scatters == (threads == 1)  # the generic path's scatter, or the fast path's reshape
    torch.testing.assert_close(got, expected, atol=0, rtol=0)
    assert gb.fast_paths_enabled()  # eager code always takes them


def test_compile_with_fast_paths_uses_a_cached_layout_and_never_detects():
    block = gb.NodeBlock(lambda x: x, use_nodes=False, use_globals=False, reducer="sum")

    def run(graph):
        return block(graph).nodes

    with gb.fast_paths(True, compiled=True):
        fresh = regular_graph(2, 3, 2)
        fresh_ops = _traced_ops(run, fresh)
        assert layouts(fresh) == {}  # no detection (a host sync) ran while tracing
        assert any("index_add" in op for op in fresh_ops)  # the generic path

        seen = regular_graph(2, 3, 2)
        expected = run(seen)  # eager: detects and caches the layout
        seen_ops = _traced_ops(run, seen)
        assert not any("index_add" in op or "scatter" in op for op in seen_ops)  # the fast path
        torch._dynamo.reset()
        compiled = torch.compile(run, backend="eager", fullgraph=True)
        torch.testing.assert_close(compiled(seen), expected, atol=0, rtol=0)


def test_fast_paths_settings_restore_and_reject_non_bools():
    assert (gb.fast_paths_enabled(), gb.layout._compiled) == (True, "auto")
    with gb.fast_paths(False, compiled=True):
        assert not gb.fast_paths_enabled() and gb.layout._compiled is True
        with gb.fast_paths(True):  # compiled=None keeps the outer setting
            assert gb.layout._compiled is True
    assert (gb.fast_paths_enabled(), gb.layout._compiled) == (True, "auto")
    with pytest.raises(TypeError, match="compiled: expected True, False, 'auto' or None"):
        gb.set_fast_paths(True, compiled="yes")


# ----------------------------------------------------------------------------- block layout (identical graphs)


def block_graph(num_graphs: int, nodes: int, edges: int, seed: int = 0, sort: bool = True) -> gb.GraphsTuple:
    """``num_graphs`` copies of one random structure (``edges`` random edges between ``nodes`` nodes)."""
    gen = torch.Generator().manual_seed(seed)
    local_receivers = torch.randint(0, nodes, (edges,), generator=gen)
    local_senders = torch.randint(0, nodes, (edges,), generator=gen)
    if sort:
        order = torch.argsort(local_receivers * nodes + local_senders)
        local_receivers, local_senders = local_receivers[order], local_senders[order]
    offsets = (torch.arange(num_graphs) * nodes).repeat_interleave(edges)
    return gb.GraphsTuple(
        nodes=torch.randn(num_graphs * nodes, 3, generator=gen, dtype=torch.float64),
        edges=torch.randn(num_graphs * edges, 2, generator=gen, dtype=torch.float64),
        senders=local_senders.repeat(num_graphs) + offsets,
        receivers=local_receivers.repeat(num_graphs) + offsets,
        globals=torch.randn(num_graphs, 2, generator=gen, dtype=torch.float64),
        n_node=torch.full((num_graphs,), nodes),
        n_edge=torch.full((num_graphs,), edges),
    )


def fully_connected_graph(num_graphs: int, nodes: int) -> gb.GraphsTuple:
    """Every ``j -> i``, ``i != j``, sorted by receiver: a regular and a block layout."""
    r, s = torch.meshgrid(torch.arange(nodes), torch.arange(nodes), indexing="ij")
    keep = r != s
    graph = block_graph(num_graphs, nodes, int(keep.sum()))
    offsets = (torch.arange(num_graphs) * nodes).repeat_interleave(int(keep.sum()))
    return graph.replace(senders=s[keep].repeat(num_graphs) + offsets, receivers=r[keep].repeat(num_graphs) + offsets)


def block_of(graph):
    return graph._cache.get(("block_layout",), "not detected")


def test_block_layout_finds_copies_of_one_structure():
    graph = fully_connected_graph(3, 4)
    layout = gb.block_layout(graph.senders, graph.receivers, graph.n_node, graph.n_edge, graph.num_nodes)
    assert layout.nodes == 4
    assert layout.receivers.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]
    assert layout.senders.tolist() == [1, 2, 3, 0, 2, 3, 0, 1, 3, 0, 1, 2]
    unsorted = block_graph(2, 5, 7, sort=False)
    assert gb.block_layout(unsorted.senders, unsorted.receivers, unsorted.n_node, unsorted.n_edge, 10) is not None


def _block_layout_of(graph):
    return gb.block_layout(graph.senders, graph.receivers, graph.n_node, graph.n_edge, graph.num_nodes)


def test_block_layout_rejects_everything_else():
    assert _block_layout_of(regular_graph(3, 4, 2)) is None  # a different random pattern in each graph
    assert _block_layout_of(corner_case_batch(dtype=torch.float64)) is None  # graphs of different sizes
    graph = fully_connected_graph(2, 3)
    moved = graph.senders.clone()
    moved[-1] -= 1  # one edge of the last graph from another node
    assert _block_layout_of(graph.replace(senders=moved)) is None
    # Equal sizes but graph 1 holds 4 edges and graph 0 none (same total): not copies.
    assert _block_layout_of(graph.replace(n_edge=torch.tensor([0, 12]))) is None
    # The same local pattern in every graph, but into the next graph (an invalid batch): not taken.
    crossing = block_graph(2, 3, 4)
    assert _block_layout_of(crossing.replace(senders=crossing.senders + 3)) is None
    assert _block_layout_of(crossing.replace(receivers=crossing.receivers - 3)) is None
    no_edges = block_graph(2, 3, 0)
    assert _block_layout_of(no_edges) is None


@pytest.mark.parametrize("reducer", REDUCERS)
@pytest.mark.parametrize(
    "make",
    [
        lambda: fully_connected_graph(3, 4),
        lambda: block_graph(3, 5, 9, sort=False),
        lambda: block_graph(1, 4, 6),
        lambda: block_graph(4, 2, 6, seed=3),
    ],
)
def test_block_layout_equals_generic_path(make, reducer):
    graph = make()
    assert_same_as_generic(network(graph, reducer), graph)
    assert block_of(graph) is not None  # the block path was taken


def test_block_layout_on_more_columns_than_one_hot_falls_back(monkeypatch):
    # Above ONE_HOT_MAX_COLUMNS the parts are gathered one by one (receivers as a broadcast where regular).
    monkeypatch.setattr(gb.mlp, "ONE_HOT_MAX_COLUMNS", 4)
    for graph in (fully_connected_graph(3, 4), block_graph(2, 5, 8, sort=False)):
        assert_same_as_generic(network(graph, "mean"), graph)


def test_one_hot_gather_is_taken_and_has_no_scatter():
    graph = fully_connected_graph(3, 4)
    net = gb.EdgeBlock(gb.MLP([8], 4, in_size=2 + 3 + 3 + 2)).double()
    net(graph)
    with torch.profiler.profile() as prof:
        inputs = graph.nodes.detach().requires_grad_()
        net(graph.replace(nodes=inputs)).edges.sum().backward()
    names = {event.name for event in prof.events()}
    assert "_OneHotGather" in names
    assert not any("index_add" in n or "scatter" in n or "index_select" in n for n in names)


def test_concat_linear_block_parts_equal_the_concatenation():
    graph = block_graph(3, 4, 5, sort=False)
    layout = _block_layout_of(graph)
    receivers = gb.BlockIndex(graph.receivers, layout.receivers, layout.nodes)
    senders = gb.BlockIndex(graph.senders, layout.senders, layout.nodes)
    graph_of_edge = gb.RepeatIndex(graph.edge_graph_index(), 5)
    nodes, edges, glob = graph.nodes, graph.edges, graph.globals
    for parts in (
        [(edges, None), (nodes, receivers), (nodes, senders), (glob, graph_of_edge)],
        [(nodes, senders)],
        [(nodes, receivers), (edges, None), (nodes[:, :1], senders), (edges, None)],
        [(glob, graph_of_edge), (nodes, senders), (nodes, graph.receivers)],
    ):
        width = sum(v.shape[1] for v, _ in parts)
        for bias in (True, False):
            layer = gb.ConcatLinear(width, 6, bias=bias).double()
            torch.testing.assert_close(layer.forward_parts(parts), layer(gb.concat_parts(parts)))
        plain = [(v, i.index if isinstance(i, (gb.RepeatIndex, gb.BlockIndex)) else i) for v, i in parts]
        torch.testing.assert_close(gb.concat_parts(parts), gb.concat_parts(plain))


def test_plain_models_get_block_parts_concatenated():
    # A model without forward_parts gets the concatenation; receivers with `times` are repeated rows.
    graph = fully_connected_graph(2, 4)
    linear = nn.Linear(2 + 3 + 3 + 2, 4, dtype=torch.float64)
    block = gb.EdgeBlock(lambda x: linear(x))
    with gb.fast_paths(False):
        expected = block(graph).edges
    torch.testing.assert_close(block(graph).edges, expected)
    layout = block_of(graph)
    receivers = gb.BlockIndex(graph.receivers, layout.receivers, layout.nodes, times=3)
    torch.testing.assert_close(gb.mlp.gather_part((graph.nodes, receivers)), graph.nodes[graph.receivers])


def test_block_gather_double_backward_equals_generic_path():
    graph = fully_connected_graph(2, 4)
    net = network(graph, "mean")

    def second_order(fast: bool):
        nodes = graph.nodes.detach().requires_grad_()
        with gb.fast_paths(fast):
            out = net(graph.replace(nodes=nodes))
        weights = torch.linspace(-1, 1, out.edges.numel(), dtype=torch.float64).view_as(out.edges)
        params = [nodes] + list(net.parameters())
        loss = (weights * out.edges).sum() + out.nodes.pow(2).sum()  # the global model is not used
        grads = torch.autograd.grad(loss, params, create_graph=True, allow_unused=True)
        second = torch.autograd.grad(sum(g.pow(2).sum() for g in grads if g is not None), params, allow_unused=True)
        return [torch.zeros_like(p) if g is None else g for p, g in zip(params, second)]

    fast, slow = second_order(True), second_order(False)
    assert block_of(graph) is not None
    for a, b in zip(fast, slow):
        torch.testing.assert_close(a, b)


def test_models_without_the_block_flag_get_repeat_or_tensor_indices():
    graph = fully_connected_graph(2, 3)
    seen = []

    class RepeatOnly(nn.Module):
        accepts_repeat_index = True

        def __init__(self):
            super().__init__()
            self.linear = gb.ConcatLinear(2 + 3 + 3 + 2, 4).double()

        def forward_parts(self, parts):
            seen.extend(type(index) for _, index in parts)
            return self.linear.forward_parts(parts)

    model = RepeatOnly()
    with gb.fast_paths(False):
        expected = gb.EdgeBlock(model)(graph).edges
    seen.clear()
    torch.testing.assert_close(gb.EdgeBlock(model)(graph).edges, expected)
    assert block_of(graph) is not None
    assert seen == [type(None), gb.RepeatIndex, torch.Tensor, gb.RepeatIndex]


@pytest.mark.parametrize("reducer", REDUCERS)
def test_kit_on_block_graphs(reducer):
    # The kit's permutations break the block layout: the permuted graphs take the other paths.
    graph = fully_connected_graph(3, 4)
    net = network(graph, reducer)
    assert_permutation_equivariant(net, graph, trials=2)
    assert_batch_consistent(net, graph)
    assert block_of(graph) is not None


@SETTINGS
@given(
    graphs=st.integers(1, 4),
    nodes=st.integers(1, 5),
    edges=st.integers(1, 8),
    seed=st.integers(0, 1000),
    sort=st.booleans(),
    reducer=st.sampled_from(REDUCERS),
)
def test_drawn_block_graphs(graphs, nodes, edges, seed, sort, reducer):
    graph = block_graph(graphs, nodes, edges, seed, sort)
    net = network(graph, reducer)
    assert_same_as_generic(net, graph)
    assert_batch_consistent(net, graph)


def test_compile_uses_a_cached_block_layout():
    graph = fully_connected_graph(2, 3)
    net = gb.GraphNetwork(gb.MLP([8], 4, in_size=2 + 3 + 3), gb.MLP([8], 5, in_size=3 + 4)).double()

    def run(graph):
        return net(graph).nodes

    expected = run(graph)  # eager: detects and caches the layouts
    with gb.fast_paths(True, compiled=True):
        ops = _traced_ops(run, graph)
        assert not any("index_add" in op or "index_select" in op or "scatter" in op for op in ops)
        torch._dynamo.reset()
        torch.testing.assert_close(torch.compile(run, backend="eager", fullgraph=True)(graph), expected)


# ----------------------------------------------------------------------------- nodes only (forward_nodes)


def nodes_and_grads(fn, graph: gb.GraphsTuple, params) -> list[torch.Tensor]:
    """``fn``'s node output and the gradients of a fixed weighting of it wrt the input features and ``params``."""
    inputs = [t.detach().requires_grad_() for t in (graph.nodes, graph.edges, graph.globals)]
    nodes = fn(graph.replace(nodes=inputs[0], edges=inputs[1], globals=inputs[2]))
    weights = torch.linspace(-1, 1, nodes.numel(), dtype=nodes.dtype).view_as(nodes)
    grads = torch.autograd.grad((weights * nodes).sum(), inputs + list(params), allow_unused=True)
    return [nodes.detach()] + [torch.zeros_like(p) if g is None else g for p, g in zip(inputs + list(params), grads)]


def irregular_graph() -> gb.GraphsTuple:
    """Unsorted random edges: nodes without in-edges or out-edges (empty segments), no regular layout."""
    gen = torch.Generator().manual_seed(3)
    graph = regular_graph(3, 5, 2)
    senders = torch.randint(0, 15, (graph.num_edges,), generator=gen)
    receivers = torch.randint(0, 5, (graph.num_edges,), generator=gen)  # graph 0 only: graphs 1 and 2 receive none
    graph = graph.replace(senders=senders % 5, receivers=receivers, n_edge=torch.tensor([graph.num_edges, 0, 0]))
    return graph


@pytest.mark.parametrize("reducer", REDUCERS)
@pytest.mark.parametrize(
    "make",
    [lambda: regular_graph(3, 4, 3), lambda: fully_connected_graph(3, 4), irregular_graph],
    ids=["regular", "block", "irregular"],
)
def test_forward_nodes_equals_the_nodes_of_forward(make, reducer):
    graph = make()
    net = network(graph, reducer)  # edge MLP ending in a linear layer, received and sent edges, globals
    want = nodes_and_grads(lambda g: net(g).nodes, graph, net.parameters())
    for fast in (True, False):
        with gb.fast_paths(fast):
            got = nodes_and_grads(net.forward_nodes, graph, net.parameters())
        for i, (a, b) in enumerate(zip(got, want)):
            torch.testing.assert_close(a, b, msg=f"fast={fast}: output/gradient {i}")


def test_forward_nodes_moves_the_last_edge_layer_onto_the_nodes():
    graph = fully_connected_graph(3, 4)
    net = network(graph, "mean")
    last = net.edge_block.model.rest[-1].weight

    class RowsOfLastLayer(torch.overrides.TorchFunctionMode):
        """Records the rows of every linear map by the edge model's last weight."""

        def __init__(self):
            super().__init__()
            self.rows = []

        def __torch_function__(self, func, types, args=(), kwargs=None):
            if func is torch.nn.functional.linear and args[1] is last:
                self.rows.append(args[0].shape[0])
            return func(*args, **(kwargs or {}))

    with RowsOfLastLayer() as mode:
        net.forward_nodes(graph)
    assert mode.rows == [graph.num_nodes, graph.num_nodes]  # received and sent edges, on the N node rows
    with RowsOfLastLayer() as mode, gb.fast_paths(False):
        net.forward_nodes(graph)
    assert mode.rows == [graph.num_edges]


def test_forward_nodes_gradcheck():
    graph = fully_connected_graph(2, 3)
    for reducer in ("sum", "mean"):
        net = network(graph, reducer)

        def fn(nodes, edges, net=net):
            return net.forward_nodes(graph.replace(nodes=nodes, edges=edges))

        inputs = (graph.nodes.detach().requires_grad_(), graph.edges.detach().requires_grad_())
        assert torch.autograd.gradcheck(fn, inputs)


@pytest.mark.parametrize("residual", [True, False])
def test_stack_forward_nodes_equals_the_nodes_of_forward(residual):
    graph = fully_connected_graph(3, 4)
    torch.manual_seed(0)
    fn, fe = graph.nodes.shape[1], graph.edges.shape[1]
    edge_fn = gb.MLP([6], fe, in_size=fe + 2 * fn, activation="tanh")
    hops = [
        gb.GraphNetwork(gb.MLP([6], fe, in_size=fe + 2 * fn, activation="tanh"), gb.MLP([6], fn, in_size=fn + fe)),
        gb.GraphNetwork(edge_fn, gb.MLP([6], fn, in_size=fn + fe), reducer="mean"),
        gb.GraphNetwork(lambda x: edge_fn(x), gb.MLP([6], fn, in_size=fn + fe)),  # a plain model: no split
    ]
    for blocks in (hops[:2], hops, hops[:1] + [gb.GraphIndependent(node_model=nn.Linear(fn, fn))]):
        stack = gb.Stack(blocks, residual=residual).double()
        want = nodes_and_grads(lambda g, stack=stack: stack(g).nodes, graph, stack.parameters())
        got = nodes_and_grads(stack.forward_nodes, graph, stack.parameters())
        for i, (a, b) in enumerate(zip(got, want)):
            torch.testing.assert_close(a, b, msg=f"output/gradient {i}")
    assert gb.Stack([]).forward_nodes(graph) is graph.nodes


# ----------------------------------------------------------------------------- residual fold (forward_residual)


def residual_hop(graph: gb.GraphsTuple, reducer: str, activation: str = "relu", sent: bool = False, seed: int = 0):
    """A hop whose edge output has the input edge width: ``GraphNetwork.forward_residual`` folds its edge residual."""
    torch.manual_seed(seed)
    fn, fe = graph.nodes.shape[1], graph.edges.shape[1]
    node_in = fn + fe * (2 if sent else 1)
    return gb.GraphNetwork(
        gb.MLP([6], fe, in_size=fe + 2 * fn, activation=activation),
        gb.MLP([6], fn, in_size=node_in, activation=activation),
        reducer=reducer,
        node_block_opt={"use_sent_edges": sent},
    ).to(graph.nodes.dtype)


def residual_stack(graph: gb.GraphsTuple, reducer: str, activation: str = "relu", sent: bool = False) -> gb.Stack:
    return gb.Stack([residual_hop(graph, reducer, activation, sent, seed) for seed in range(2)], residual=True)


def fields_and_grads(fn, graph: gb.GraphsTuple, params) -> list[torch.Tensor]:
    """``fn``'s node and edge outputs, and the gradients of a fixed weighting of them wrt the inputs and ``params``."""
    inputs = [t.detach().requires_grad_() for t in (graph.nodes, graph.edges)]
    out = fn(graph.replace(nodes=inputs[0], edges=inputs[1]))
    loss = sum((torch.linspace(-1, 1, t.numel(), dtype=t.dtype).view_as(t) * t).sum() for t in (out.nodes, out.edges))
    grads = torch.autograd.grad(loss, inputs + list(params), allow_unused=True)
    return [out.nodes.detach(), out.edges.detach()] + [
        torch.zeros_like(p) if g is None else g for p, g in zip(inputs + list(params), grads)
    ]


@pytest.mark.parametrize("activation", ["relu", "tanh", "gelu"])
@pytest.mark.parametrize("sent", [False, True])
@pytest.mark.parametrize("reducer", ["sum", "mean", "max"])
@pytest.mark.parametrize(
    "make",
    [lambda: regular_graph(3, 4, 3), lambda: fully_connected_graph(3, 4), irregular_graph],
    ids=["regular", "block", "irregular"],
)
def test_residual_fold_equals_the_generic_path(make, reducer, sent, activation):
    graph = make()
    stack = residual_stack(graph, reducer, activation, sent)
    with gb.fast_paths(False):
        want = fields_and_grads(stack, graph, stack.parameters())
    got = fields_and_grads(stack, graph, stack.parameters())
    for i, (a, b) in enumerate(zip(got, want)):
        torch.testing.assert_close(a, b, msg=f"output/gradient {i}")
    hop = stack.blocks[0]
    regular = gb.repeat_count(graph.receivers, graph.num_nodes) is not None
    regular &= not sent or gb.repeat_count(graph.senders, graph.num_nodes) is not None
    assert (hop._residual_fold(graph) is not None) == (reducer != "max" and regular)
    torch.testing.assert_close(hop.forward_residual(graph).edges, gb.residual_add(hop(graph), graph).edges)


class _LinearRows(torch.overrides.TorchFunctionMode):
    """Records the rows of every ``F.linear`` by ``weight``, and whether an ``addmm_`` used it."""

    def __init__(self, weight):
        super().__init__()
        self.weight, self.rows, self.addmm_ = weight, [], 0

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if func is torch.nn.functional.linear and args[1] is self.weight:
            self.rows.append(args[0].shape[0])
        if func is torch.Tensor.addmm_:
            self.addmm_ += 1
        return func(*args, **(kwargs or {}))


def test_residual_fold_applies_the_last_edge_layer_on_node_rows_and_folds_the_residual():
    graph = fully_connected_graph(3, 4)
    stack = residual_stack(graph, "mean")
    last = stack.blocks[0].edge_block.model.rest[-1].weight
    with _LinearRows(last) as mode:
        stack(graph)
    assert mode.rows == [graph.num_nodes] and mode.addmm_ >= 1  # the aggregation on nodes, edges by addmm_
    with _LinearRows(last) as mode, gb.fast_paths(False):
        stack(graph)
    assert mode.rows == [graph.num_edges]


def test_residual_fold_falls_back_where_it_does_not_apply():
    graph = regular_graph(2, 4, 3)
    fn, fe, fg = graph.nodes.shape[1], graph.edges.shape[1], graph.globals.shape[1]
    torch.manual_seed(0)
    with_global = gb.GraphNetwork(
        gb.MLP([6], fe, in_size=fe + 2 * fn), gb.MLP([6], fn, in_size=fn + fe), gb.MLP([6], fg, in_size=fn + fe)
    ).double()
    wider = gb.GraphNetwork(gb.MLP([6], fe + 1, in_size=fe + 2 * fn), gb.MLP([6], fn, in_size=fn + fe + 1)).double()
    edge_mlp = gb.MLP([6], fe, in_size=fe + 2 * fn).double()
    plain = gb.GraphNetwork(lambda x: edge_mlp(x), residual_hop(graph, "sum").node_block.model)  # no forward_parts
    hooked = residual_hop(graph, "sum")
    calls = []
    hooked.edge_block.register_forward_hook(lambda module, args, out: calls.append(out.edges.shape))

    class Custom(gb.GraphNetwork):
        def forward(self, graph):
            return super().forward(graph).replace(edges=graph.edges * 0)

    custom = Custom(hooked.edge_block.model, hooked.node_block.model)
    for hop in (with_global, wider, plain, hooked, custom):
        assert hop._residual_fold(graph) is None
        for field in ("nodes", "edges", "globals"):
            want = getattr(gb.residual_add(hop(graph), graph), field)
            torch.testing.assert_close(getattr(gb.Stack([hop], residual=True)(graph), field), want)
    assert calls  # the hook ran: the blocks were called
    assert residual_hop(graph, "sum").float()._residual_fold(graph) is None  # float32 weights, float64 edges


def test_residual_fold_gradcheck():
    graph = fully_connected_graph(2, 3)
    for activation in ("relu", "tanh"):
        stack = residual_stack(graph, "mean", activation, sent=True)

        def fn(nodes, edges, stack=stack):
            out = stack(graph.replace(nodes=nodes, edges=edges))
            return out.nodes, out.edges

        inputs = (graph.nodes.detach().requires_grad_(), graph.edges.detach().requires_grad_())
        assert torch.autograd.gradcheck(fn, inputs)


def test_residual_fold_keeps_the_kit_checks():
    graph = fully_connected_graph(3, 4)
    stack = residual_stack(graph, "mean")
    assert_permutation_equivariant(stack, graph)
    assert_batch_consistent(stack, graph)


# ----------------------------------------------------------------------------- forward hooks on block models


@pytest.mark.parametrize("nodes_only", [False, True])
def test_forward_hooks_on_an_mlp_block_model_run_and_change_nothing(nodes_only):
    """Blocks call an MLP's ``forward_parts`` (which bypasses ``nn.Module.__call__``) only where it has no
    hooks: a hook on an edge or node MLP runs once per call, and the outputs equal the hook-free ones."""
    torch.manual_seed(0)
    net = gb.GraphNetwork(edge_model=gb.MLP([8], 4, in_size=3 * 4), node_model=gb.MLP([8], 4, in_size=2 * 4))
    graph = gb.GraphsTuple(
        nodes=torch.randn(3, 4),
        edges=torch.randn(6, 4),
        senders=torch.tensor([1, 2, 0, 2, 0, 1]),
        receivers=torch.tensor([0, 0, 1, 1, 2, 2]),
        n_node=torch.tensor([3]),
        n_edge=torch.tensor([6]),
        globals=None,
    )
    run = (lambda g: net.forward_nodes(g)) if nodes_only else (lambda g: net(g).nodes)
    plain = run(graph)
    calls: list[str] = []
    handles = [
        net.edge_block.model.register_forward_hook(lambda m, args, out: calls.append("edge")),
        net.node_block.model.register_forward_pre_hook(lambda m, args: calls.append("node")),
    ]
    hooked = run(graph)
    for handle in handles:
        handle.remove()
    assert sorted(calls) == ["edge", "node"]
    torch.testing.assert_close(hooked, plain)


# ----------------------------------------------------------------------------- hetero block layout, nodes only, fold


def block_hetero(num_graphs: int = 3, a: int = 4, b: int = 2, globals_: bool = False) -> gb.HeteroGraphsTuple:
    """Copies of one structure, as the pursuit observations: ``a->a`` fully connected (no self-loops) and
    every ``b`` sending to every ``a``, both sorted by receiver; float64 features of widths 3 (nodes) and 2."""
    gen = torch.Generator().manual_seed(5)
    idx = torch.arange(a)
    r, s = torch.meshgrid(idx, idx, indexing="ij")
    keep = r != s
    aa_r, aa_s = r[keep], s[keep]
    ba_r, ba_s = idx.repeat_interleave(b), torch.arange(b).repeat(a)
    graphs = torch.arange(num_graphs)

    def tile(local: torch.Tensor, size: int) -> torch.Tensor:
        return (local.repeat(num_graphs) + (graphs * size).repeat_interleave(local.numel())).long()

    return gb.HeteroGraphsTuple(
        nodes={
            "a": torch.randn(num_graphs * a, 3, generator=gen, dtype=torch.float64),
            "b": torch.randn(num_graphs * b, 3, generator=gen, dtype=torch.float64),
        },
        n_node={"a": torch.full((num_graphs,), a), "b": torch.full((num_graphs,), b)},
        edges={
            ET: torch.randn(num_graphs * aa_r.numel(), 2, generator=gen, dtype=torch.float64),
            BA: torch.randn(num_graphs * ba_r.numel(), 2, generator=gen, dtype=torch.float64),
        },
        senders={ET: tile(aa_s, a), BA: tile(ba_s, b)},
        receivers={ET: tile(aa_r, a), BA: tile(ba_r, a)},
        n_edge={ET: torch.full((num_graphs,), aa_r.numel()), BA: torch.full((num_graphs,), ba_r.numel())},
        globals=torch.randn(num_graphs, 2, generator=gen, dtype=torch.float64) if globals_ else None,
    )


def residual_hetero_hop(reducer: str, activation: str = "tanh", seed: int = 0, update_b: bool = True):
    """A hetero hop whose edge outputs have their input widths (2): ``forward_residual`` folds them."""
    torch.manual_seed(seed)
    node_models = {"a": gb.MLP([5], 3, in_size=3 + 2 + 2, activation=activation)}
    if update_b:
        node_models["b"] = gb.MLP([5], 3, in_size=3, activation=activation)
    return gb.HeteroGraphNetwork(
        {et: gb.MLP([5], 2, in_size=2 + 3 + 3, activation=activation) for et in (ET, BA)},
        node_models,
        reducer=reducer,
    ).double()


def hetero_outputs_and_grads(fn, graph: gb.HeteroGraphsTuple, params, edges_too: bool = True) -> list[torch.Tensor]:
    """``fn``'s node (and edge) outputs and the gradients of a fixed weighting of them wrt the inputs and ``params``."""
    nodes = {t: x.detach().requires_grad_() for t, x in graph.nodes.items()}
    edges = {et: x.detach().requires_grad_() for et, x in graph.edges.items()}
    out = fn(graph.replace(nodes=nodes, edges=edges))
    out_nodes = out if isinstance(out, dict) else out.nodes
    fields = [out_nodes[t] for t in sorted(out_nodes)]
    if edges_too:
        fields += [out.edges[et] for et in sorted(out.edges)]
    loss = sum((torch.linspace(-1, 1, t.numel(), dtype=t.dtype).view_as(t) * t).sum() for t in fields)
    inputs = [nodes[t] for t in sorted(nodes)] + [edges[et] for et in sorted(edges)]
    grads = torch.autograd.grad(loss, inputs + list(params), allow_unused=True)
    return [t.detach() for t in fields] + [
        torch.zeros_like(p) if g is None else g for p, g in zip(inputs + list(params), grads)
    ]


def test_hetero_block_layout_has_the_sender_node_count_of_its_own_type():
    graph = block_hetero(3, a=4, b=2)
    layout = gb.layout.hetero_block_layout(graph, BA)
    assert layout is not None and (layout.nodes, layout.sender_nodes, layout.source_nodes) == (4, 2, 2)
    assert layout.receivers.tolist() == [0, 0, 1, 1, 2, 2, 3, 3] and layout.senders.tolist() == [0, 1] * 4
    same = gb.layout.hetero_block_layout(graph, ET)
    assert same is not None and same.source_nodes == 4
    assert gb.block_layout(graph.senders[ET], graph.receivers[ET], graph.n_node["a"], graph.n_edge[ET], 12) is not None
    assert (
        gb.block_layout(graph.senders[ET], graph.receivers[ET], graph.n_node["a"], graph.n_edge[ET], 12).sender_nodes
        is None
    )
    # a sender outside its graph's own b nodes, or another structure in one graph: no layout
    moved = graph.replace(senders={**graph.senders, BA: torch.roll(graph.senders[BA], 1)})
    assert gb.layout.hetero_block_layout(moved, BA) is None
    with gb.fast_paths(False):
        assert gb.layout.hetero_block_layout(graph, BA) is None


@pytest.mark.parametrize("reducer", ["sum", "mean", "max"])
@pytest.mark.parametrize("make", [block_hetero, regular_hetero], ids=["block", "regular"])
def test_hetero_forward_nodes_equals_the_nodes_of_forward(make, reducer):
    graph = make()
    graph = graph.replace(globals=None)
    net = residual_hetero_hop(reducer)
    with gb.fast_paths(False):
        want = hetero_outputs_and_grads(lambda g: net(g).nodes, graph, net.parameters(), edges_too=False)
    got = hetero_outputs_and_grads(net.forward_nodes, graph, net.parameters(), edges_too=False)
    for i, (a, b) in enumerate(zip(got, want)):
        torch.testing.assert_close(a, b, msg=f"output/gradient {i}")


def test_hetero_forward_nodes_moves_the_last_edge_layer_onto_the_nodes_and_skips_unread_edge_types():
    graph = block_hetero()
    net = residual_hetero_hop("mean", update_b=False)
    last = net.edge_block.models[str(ET)].rest[-1].weight
    with _LinearRows(last) as mode:
        net.forward_nodes(graph)
    assert mode.rows == [graph.num_nodes["a"]]
    with _LinearRows(last) as mode, gb.fast_paths(False):
        net.forward_nodes(graph)
    assert mode.rows == [graph.num_edges[ET]]
    # no node model reads the edges of a type that only reaches "b": its edge model is not run
    ab = gb.EdgeType("a", "b")
    flipped = graph.replace(
        edges={ab: graph.edges[BA]},
        senders={ab: graph.receivers[BA]},
        receivers={ab: graph.senders[BA]},
        n_edge={ab: graph.n_edge[BA]},
    )
    torch.manual_seed(0)
    only_a = gb.HeteroGraphNetwork(
        {ab: gb.MLP([5], 2, in_size=8)}, {"a": gb.MLP([5], 3, in_size=3)}, reducer="sum"
    ).double()
    unread = only_a.edge_block.models[str(ab)].first.weight
    with _LinearRows(unread) as mode:
        nodes = only_a.forward_nodes(flipped)
    assert mode.rows == [] and nodes["b"] is flipped.nodes["b"]
    torch.testing.assert_close(nodes["a"], only_a(flipped).nodes["a"])


@pytest.mark.parametrize("activation", ["relu", "tanh"])
@pytest.mark.parametrize("reducer", ["sum", "mean", "max"])
@pytest.mark.parametrize("make", [block_hetero, regular_hetero], ids=["block", "regular"])
def test_hetero_residual_fold_equals_the_generic_path(make, reducer, activation):
    graph = make().replace(globals=None)
    stack = gb.Stack([residual_hetero_hop(reducer, activation, seed) for seed in range(2)], residual=True)
    with gb.fast_paths(False):
        want = hetero_outputs_and_grads(stack, graph, stack.parameters())
    got = hetero_outputs_and_grads(stack, graph, stack.parameters())
    for i, (a, b) in enumerate(zip(got, want)):
        torch.testing.assert_close(a, b, msg=f"output/gradient {i}")
    with gb.fast_paths(False):
        want_nodes = hetero_outputs_and_grads(stack.forward_nodes, graph, stack.parameters(), edges_too=False)
    got_nodes = hetero_outputs_and_grads(stack.forward_nodes, graph, stack.parameters(), edges_too=False)
    for i, (a, b) in enumerate(zip(got_nodes, want_nodes)):
        torch.testing.assert_close(a, b, msg=f"forward_nodes output/gradient {i}")


def test_hetero_residual_fold_applies_the_last_edge_layer_on_node_rows():
    graph = block_hetero()
    hop = residual_hetero_hop("mean")
    last = hop.edge_block.models[str(ET)].rest[-1].weight
    with _LinearRows(last) as mode:
        out = gb.Stack([hop], residual=True)(graph)
    assert mode.rows == [graph.num_nodes["a"]] and mode.addmm_ >= 2  # each edge type's edges by addmm_
    gb.testing.assert_graphs_close(out, gb.residual_add(hop(graph), graph))


def test_hetero_residual_fold_falls_back_with_a_global_model_or_hooks():
    graph = block_hetero(globals_=True)
    torch.manual_seed(0)
    with_global = gb.HeteroGraphNetwork(
        {et: gb.MLP([5], 2, in_size=8) for et in (ET, BA)},
        {"a": gb.MLP([5], 3, in_size=7)},
        gb.MLP([5], 2, in_size=3 + 3 + 2 + 2),
        reducer="mean",
    ).double()
    hooked = residual_hetero_hop("mean")
    calls = []
    hooked.edge_block.register_forward_hook(lambda module, args, out: calls.append(1))
    for hop in (with_global, hooked):
        last = hop.edge_block.models[str(ET)].rest[-1].weight
        with _LinearRows(last) as mode:
            got = gb.Stack([hop], residual=True)(graph)
        assert mode.rows == [graph.num_edges[ET]]
        gb.testing.assert_graphs_close(got, gb.residual_add(hop(graph), graph))
    assert calls


def test_hetero_fast_paths_keep_the_kit_checks_and_gradcheck():
    graph = block_hetero(2, a=3, b=1).replace(globals=None)
    stack = gb.Stack([residual_hetero_hop("mean", seed=s) for s in range(2)], residual=True)
    assert_permutation_equivariant(stack, graph)
    assert_batch_consistent(stack, graph)

    def fn(a, b, e_aa, e_ba):
        out = stack(graph.replace(nodes={"a": a, "b": b}, edges={ET: e_aa, BA: e_ba}))
        return out.nodes["a"], out.edges[ET], out.edges[BA]

    inputs = tuple(
        x.detach().requires_grad_() for x in (graph.nodes["a"], graph.nodes["b"], graph.edges[ET], graph.edges[BA])
    )
    assert torch.autograd.gradcheck(fn, inputs)
