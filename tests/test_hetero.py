"""Heterogeneous blocks, HeteroGraphNetwork, add_reversed_edges and from_homogeneous."""

from __future__ import annotations

import itertools

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import graphblocks as gb
from graphblocks import EdgeType
from graphblocks.testing import (
    assert_batch_consistent,
    assert_graphs_equal,
    assert_permutation_equivariant,
    corner_case_batch,
    hetero_corner_case_batch,
    hetero_graphs_tuples,
)

SETTINGS = settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
REDUCERS = gb.REDUCERS
TYPE_COMBINES = gb.TYPE_COMBINES
FN, FE, FG = 3, 2, 2


def mlp(out: int, in_size=None, dtype=torch.float32) -> gb.MLP:
    return gb.MLP([5], out, in_size=in_size, activation="tanh").to(dtype)


def identity(x):
    return x


def flag_combos(names):
    for values in itertools.product([False, True], repeat=len(names)):
        if any(values):
            yield dict(zip(names, values))


def check_properties(module, graph, trials=1):
    assert_permutation_equivariant(module, graph, graphs=True, trials=trials)
    assert_batch_consistent(module, graph)


def has_input(graph, t, flags):
    """Whether HeteroNodeBlock gives node type ``t`` any input under ``flags``."""
    return bool(
        flags["use_nodes"]
        or flags["use_globals"]
        or (flags["use_received_edges"] and any(et.dst == t for et in graph.edge_types))
        or (flags["use_sent_edges"] and any(et.src == t for et in graph.edge_types))
    )


# ----------------------------------------------------------------------------- reference implementation


def graph_of(counts):
    return [g for g, c in enumerate(counts.tolist()) for _ in range(c)]


def reduce_rows(rows, width, reducer, like):
    if not rows:
        return like.new_zeros(width)
    s = torch.stack(rows)
    return {"sum": s.sum(0), "mean": s.mean(0), "max": s.max(0).values, "min": s.min(0).values}[reducer]


def combine(aggs, type_combine):
    if type_combine == "concat" or len(aggs) <= 1:
        return aggs
    s = torch.stack(aggs)
    return [{"sum": s.sum(0), "mean": s.mean(0), "max": s.max(0).values, "min": s.min(0).values}[type_combine]]


def reference_node_input(graph, t, reducer, type_combine):
    """Model input of node type t with every flag on: [nodes, received (x), sent (x), globals]."""
    node_g = graph_of(graph.n_node[t])
    ets = sorted(graph.edge_types)
    rows = []
    for i in range(graph.num_nodes[t]):
        received = [
            reduce_rows(
                [graph.edges[et][k] for k in range(graph.num_edges[et]) if graph.receivers[et][k] == i],
                FE,
                reducer,
                graph.globals,
            )
            for et in ets
            if et.dst == t
        ]
        sent = [
            reduce_rows(
                [graph.edges[et][k] for k in range(graph.num_edges[et]) if graph.senders[et][k] == i],
                FE,
                reducer,
                graph.globals,
            )
            for et in ets
            if et.src == t
        ]
        rows.append(
            torch.cat(
                [
                    graph.nodes[t][i],
                    *combine(received, type_combine),
                    *combine(sent, type_combine),
                    graph.globals[node_g[i]],
                ]
            )
        )
    return torch.stack(rows)


def reference_global_input(graph, reducer, type_combine):
    rows = []
    for g in range(graph.num_graphs):
        node_aggs = []
        for t in sorted(graph.node_types):
            ng = graph_of(graph.n_node[t])
            node_aggs.append(
                reduce_rows(
                    [graph.nodes[t][i] for i in range(graph.num_nodes[t]) if ng[i] == g], FN, reducer, graph.globals
                )
            )
        edge_aggs = []
        for et in sorted(graph.edge_types):
            eg = graph_of(graph.n_edge[et])
            edge_aggs.append(
                reduce_rows(
                    [graph.edges[et][k] for k in range(graph.num_edges[et]) if eg[k] == g], FE, reducer, graph.globals
                )
            )
        rows.append(torch.cat([*combine(node_aggs, type_combine), *combine(edge_aggs, type_combine), graph.globals[g]]))
    return torch.stack(rows)


# ----------------------------------------------------------------------------- brute force and every combination


@pytest.mark.parametrize("reducer", REDUCERS)
@pytest.mark.parametrize("type_combine", TYPE_COMBINES)
def test_node_and_global_blocks_match_reference(reducer, type_combine):
    graph = hetero_corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    block = gb.HeteroNodeBlock(
        {t: identity for t in graph.node_types},
        use_sent_edges=True,
        use_globals=True,
        reducer=reducer,
        type_combine=type_combine,
    )
    out = block(graph)
    for t in graph.node_types:
        torch.testing.assert_close(out.nodes[t], reference_node_input(graph, t, reducer, type_combine))
        assert torch.isfinite(out.nodes[t]).all()
    out = gb.HeteroGlobalBlock(identity, use_globals=True, reducer=reducer, type_combine=type_combine)(graph)
    torch.testing.assert_close(out.globals, reference_global_input(graph, reducer, type_combine))


def test_edge_block_matches_reference():
    graph = hetero_corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    out = gb.HeteroEdgeBlock({et: identity for et in graph.edge_types}, use_globals=True)(graph)
    for et in graph.edge_types:
        eg = graph_of(graph.n_edge[et])
        rows = [
            torch.cat(
                [
                    graph.edges[et][k],
                    graph.nodes[et.dst][graph.receivers[et][k]],
                    graph.nodes[et.src][graph.senders[et][k]],
                    graph.globals[eg[k]],
                ]
            )
            for k in range(graph.num_edges[et])
        ]
        expected = torch.stack(rows) if rows else torch.zeros(0, FE + 2 * FN + FG)
        assert torch.equal(out.edges[et], expected), et


def test_edge_block_every_flag_combination():
    graph = hetero_corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    for flags in flag_combos(("use_edges", "use_receiver_nodes", "use_sender_nodes", "use_globals")):
        block = gb.HeteroEdgeBlock({et: mlp(4) for et in graph.edge_types}, **flags)
        check_properties(block, graph)


@pytest.mark.parametrize("reducer", REDUCERS)
def test_node_block_every_flag_and_type_combine(reducer):
    graph = hetero_corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    for type_combine in TYPE_COMBINES:
        for flags in flag_combos(("use_nodes", "use_received_edges", "use_sent_edges", "use_globals")):
            with_input = [t for t in graph.node_types if has_input(graph, t, flags)]
            block = gb.HeteroNodeBlock(
                {t: mlp(4) for t in with_input}, reducer=reducer, type_combine=type_combine, **flags
            )
            out = block(graph)
            for t in graph.node_types:
                if t in with_input:
                    assert out.nodes[t].shape == (graph.num_nodes[t], 4)
                    assert torch.isfinite(out.nodes[t]).all()
                else:  # types without a model pass through
                    assert out.nodes[t] is graph.nodes[t]
            assert_permutation_equivariant(block, graph)
        assert_permutation_equivariant(block, graph, nodes=False, edges=False, graphs=True)
        assert_batch_consistent(block, graph)


@pytest.mark.parametrize("reducer", REDUCERS)
def test_global_block_every_flag_and_type_combine(reducer):
    graph = hetero_corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    for type_combine in TYPE_COMBINES:
        for flags in flag_combos(("use_nodes", "use_edges", "use_globals")):
            block = gb.HeteroGlobalBlock(mlp(3), reducer=reducer, type_combine=type_combine, **flags)
            assert block(graph).globals.shape == (4, 3)
            assert_permutation_equivariant(block, graph, graphs=True)
        assert_batch_consistent(block, graph)


def test_node_type_without_input_is_an_error():
    graph = hetero_corner_case_batch()
    block = gb.HeteroNodeBlock({"source": identity}, use_nodes=False, use_received_edges=True)
    with pytest.raises(gb.GraphValidationError, match=r"nodes\['source'\]: HeteroNodeBlock got no input"):
        block(graph)


# ----------------------------------------------------------------------------- hypothesis properties


def hetero_net(graph, reducer, type_combine, use_globals, use_sent):
    return gb.HeteroGraphNetwork(
        {et: mlp(FE) for et in graph.edge_types},
        {t: mlp(FN) for t in graph.node_types},
        mlp(FG),
        reducer=reducer,
        type_combine=type_combine,
        use_globals=use_globals,
        node_block_opt={"use_sent_edges": use_sent},
    )


@pytest.mark.parametrize("reducer", REDUCERS)
@SETTINGS
@given(
    graph=hetero_graphs_tuples(
        send_only_type=True,
        node_size=FN,
        edge_size=FE,
        global_size=FG,
        dtype=st.sampled_from([torch.float32, torch.float64]),
    ),
    type_combine=st.sampled_from(TYPE_COMBINES),
    use_globals=st.booleans(),
    use_sent=st.booleans(),
)
def test_hetero_graph_network_properties(reducer, graph, type_combine, use_globals, use_sent):
    net = hetero_net(graph, reducer, type_combine, use_globals, use_sent).to(graph.globals.dtype)
    out = net(graph)
    assert out.nodes["send_only"].shape == (graph.num_nodes["send_only"], FN)  # still updated
    check_properties(net, graph)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(graph=hetero_graphs_tuples(node_size=FN, edge_size=FE, global_size=FG), shared=st.booleans())
def test_hetero_stack_properties(graph, shared):
    stack = gb.Stack.from_factory(lambda: hetero_net(graph, "mean", "concat", True, False), 2, shared=shared)
    check_properties(stack, graph)


@SETTINGS
@given(graph=hetero_graphs_tuples(with_nodes=None, with_edges=None, with_globals=None))
def test_hetero_graph_independent(graph):
    module = gb.HeteroGraphIndependent(
        {et: mlp(5) for et in graph.edge_types[:1]}, {t: mlp(4) for t in graph.node_types[:1]}, mlp(6)
    )
    out = module(graph)
    t0 = graph.node_types[0]
    if graph.nodes[t0] is not None:
        assert out.nodes[t0].shape[1] == 4
    for t in graph.node_types[1:]:
        assert out.nodes[t] is graph.nodes[t]
    check_properties(module, graph)


# ----------------------------------------------------------------------------- exact match with the homogeneous network


@pytest.mark.parametrize("reducer", REDUCERS)
@pytest.mark.parametrize("type_combine", TYPE_COMBINES)
@pytest.mark.parametrize("use_globals", [False, True])
def test_single_type_equals_homogeneous_exactly(reducer, type_combine, use_globals):
    torch.manual_seed(0)
    graph = corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    fg = FG * use_globals
    edge_model = mlp(4, FE + 2 * FN + fg)
    node_model = mlp(3, FN + 4 + 4 + fg)
    global_model = mlp(2, 3 + 4 + FG)
    homo = gb.GraphNetwork(
        edge_model,
        node_model,
        global_model,
        reducer=reducer,
        use_globals=use_globals,
        node_block_opt={"use_sent_edges": True},
        global_block_opt={"use_globals": True},
    )
    hetero = gb.HeteroGraphNetwork(
        {("node", "node"): edge_model},
        {"node": node_model},
        global_model,
        reducer=reducer,
        type_combine=type_combine,
        use_globals=use_globals,
        node_block_opt={"use_sent_edges": True},
        global_block_opt={"use_globals": True},
    )
    expected = homo(graph)
    out = hetero(gb.from_homogeneous(graph))
    et = EdgeType("node", "node")
    assert torch.equal(out.nodes["node"], expected.nodes)
    assert torch.equal(out.edges[et], expected.edges)
    assert torch.equal(out.globals, expected.globals)


@pytest.mark.parametrize("reducer", REDUCERS)
def test_single_type_stack_equals_homogeneous_exactly(reducer):
    torch.manual_seed(0)
    graph = corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)

    def pair():
        e, n, g = mlp(FE, FE + 2 * FN + FG), mlp(FN, FN + FE + FG), mlp(FG, FN + FE + FG)
        homo = gb.GraphNetwork(e, n, g, reducer=reducer, use_globals=True)
        hetero = gb.HeteroGraphNetwork(
            {("node", "node"): e},
            {"node": n},
            g,
            reducer=reducer,
            use_globals=True,
            global_block_opt={"use_globals": True},
        )
        return homo, hetero

    hops = [pair() for _ in range(2)]
    homo = gb.Stack([h for h, _ in hops])(graph)
    hetero = gb.Stack([h for _, h in hops])(gb.from_homogeneous(graph))
    assert torch.equal(hetero.nodes["node"], homo.nodes)
    assert torch.equal(hetero.edges[EdgeType("node", "node")], homo.edges)
    assert torch.equal(hetero.globals, homo.globals)


# ----------------------------------------------------------------------------- send-only node types


def test_send_only_node_type_is_updated():
    graph = hetero_corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    assert all(et.dst != "source" for et in graph.edge_types)
    for type_combine in TYPE_COMBINES:
        net = gb.HeteroGraphNetwork(
            {et: mlp(FE) for et in graph.edge_types},
            {t: mlp(7) for t in graph.node_types},
            mlp(FG),
            type_combine=type_combine,
        )
        out = net(graph)
        assert set(out.nodes) == set(graph.node_types)
        assert out.nodes["source"].shape == (graph.num_nodes["source"], 7)
        # with use_sent_edges the send-only type also sees its out-edges
        net = gb.HeteroNodeBlock({"source": mlp(7)}, use_sent_edges=True, type_combine=type_combine)
        assert net(graph).nodes["source"].shape == (graph.num_nodes["source"], 7)


# ----------------------------------------------------------------------------- errors


def test_type_combine_with_mismatched_widths_is_a_clear_error():
    graph = hetero_corner_case_batch(node_size=FN, edge_size=FE, global_size=FG)
    wide = EdgeType("source", "a")
    graph = graph.replace(edges={**graph.edges, wide: torch.randn(graph.num_edges[wide], FE + 3)})
    for type_combine in ("sum", "mean", "max", "min"):
        block = gb.HeteroNodeBlock({"a": identity}, type_combine=type_combine)
        with pytest.raises(
            gb.GraphValidationError,
            match=rf"received edges of 'a': type_combine='{type_combine}' "
            r"needs the same feature width.*\[2, 5\]",
        ):
            block(graph)
        with pytest.raises(gb.GraphValidationError, match="edges per graph: type_combine"):
            gb.HeteroGlobalBlock(identity, use_nodes=False, type_combine=type_combine)(graph)
    # concat takes mismatched widths
    assert gb.HeteroNodeBlock({"a": identity})(graph).nodes["a"].shape[1] == FN + FE + FE + 3


def test_unknown_types_in_models():
    graph = hetero_corner_case_batch()
    with pytest.raises(gb.GraphValidationError, match=r"edge type x->to->a: HeteroEdgeBlock has a model"):
        gb.HeteroEdgeBlock({("x", "a"): identity})(graph)
    with pytest.raises(gb.GraphValidationError, match="node type 'x': HeteroNodeBlock has a model"):
        gb.HeteroNodeBlock({"x": identity})(graph)


def test_bad_reducer_and_type_combine():
    with pytest.raises(ValueError, match="type_combine: expected one of"):
        gb.HeteroNodeBlock({}, type_combine="prod")
    with pytest.raises(ValueError, match="type_combine: expected one of"):
        gb.HeteroGlobalBlock(identity, type_combine="prod")
    with pytest.raises(ValueError, match="reducer: expected one of"):
        gb.HeteroGraphNetwork({}, {}, reducer="median")
    with pytest.raises(ValueError, match="every use_\\* flag is False"):
        gb.HeteroEdgeBlock({}, use_edges=False, use_receiver_nodes=False, use_sender_nodes=False)


@pytest.mark.parametrize(
    "block, field, missing",
    [
        (lambda: gb.HeteroEdgeBlock({("a", "b"): identity}), "edges", r"edges\[a->to->b\]"),
        (lambda: gb.HeteroEdgeBlock({("a", "b"): identity}, use_edges=False), "nodes_b", r"nodes\['b'\]"),
        (
            lambda: gb.HeteroEdgeBlock({("source", "a"): identity}, use_edges=False),
            "nodes_source",
            r"nodes\['source'\]",
        ),
        (lambda: gb.HeteroNodeBlock({"a": identity}), "nodes_a", r"nodes\['a'\]"),
        (lambda: gb.HeteroNodeBlock({"b": identity}, use_nodes=False), "edges", r"edges\[a->to->b\]"),
        (lambda: gb.HeteroNodeBlock({"a": identity}, use_globals=True), "globals", "globals"),
        (lambda: gb.HeteroGlobalBlock(identity), "nodes_a", r"nodes\['a'\]"),
        (lambda: gb.HeteroGlobalBlock(identity, use_nodes=False), "edges", r"edges\[a->to->b\]"),
    ],
)
def test_missing_field_with_use_flag(block, field, missing):
    graph = hetero_corner_case_batch()
    if field == "edges":
        graph = graph.replace(edges={**graph.edges, EdgeType("a", "b"): None})
    elif field == "globals":
        graph = graph.replace(globals=None)
    else:
        graph = graph.replace(nodes={**graph.nodes, field.split("_", 1)[1]: None})
    with pytest.raises(gb.GraphValidationError, match=rf"^{missing}: .*needs graph"):
        block()(graph)


# ----------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("reducer", REDUCERS)
def test_gradient_flows_to_every_input_and_parameter(reducer):
    graph = hetero_corner_case_batch(dtype=torch.float64, node_size=FN, edge_size=FE, global_size=FG)
    graph = graph.map(lambda t: t.clone().requires_grad_(True))
    net = gb.HeteroGraphNetwork(
        {et: mlp(FE, dtype=torch.float64) for et in graph.edge_types},
        {t: mlp(FN, dtype=torch.float64) for t in graph.node_types},
        mlp(FG, dtype=torch.float64),
        reducer=reducer,
        use_globals=True,
    )
    out = net(graph)
    loss = sum(x.pow(2).sum() for x in out.nodes.values()) + sum(e.pow(2).sum() for e in out.edges.values())
    (loss + out.globals.pow(2).sum()).backward()
    for t, x in graph.nodes.items():
        assert x.grad is not None and x.grad.abs().sum() > 0, t
    for et, e in graph.edges.items():
        assert e.grad is not None and torch.isfinite(e.grad).all(), et
        if graph.num_edges[et]:
            assert e.grad.abs().sum() > 0, et
    assert graph.globals.grad.abs().sum() > 0
    empty = gb.hetero.edge_type_key(EdgeType("b", "b"))  # no edges anywhere: zero gradient
    for name, p in net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        if empty not in name:
            assert p.grad.abs().sum() > 0, name


# ----------------------------------------------------------------------------- add_reversed_edges, from_homogeneous


def test_add_reversed_edges():
    graph = hetero_corner_case_batch()
    out = gb.add_reversed_edges(graph, [("source", "a")])
    rev = EdgeType("a", "source", "rev_to")
    assert rev in out.edge_types and len(out.edge_types) == len(graph.edge_types) + 1
    assert torch.equal(out.senders[rev], graph.receivers[EdgeType("source", "a")])
    assert torch.equal(out.receivers[rev], graph.senders[EdgeType("source", "a")])
    assert torch.equal(out.edges[rev], graph.edges[EdgeType("source", "a")])
    out.validate()
    everything = gb.add_reversed_edges(graph, rel="back")
    assert len(everything.edge_types) == 2 * len(graph.edge_types)
    assert EdgeType("a", "a", "back") in everything.edge_types
    # after reversing, the send-only type receives messages
    net = gb.HeteroNodeBlock({"source": mlp(4)}, use_nodes=False)
    assert net(out).nodes["source"].shape == (graph.num_nodes["source"], 4)
    with pytest.raises(gb.GraphValidationError, match="already exists"):
        gb.add_reversed_edges(out, [("source", "a")])
    with pytest.raises(gb.GraphValidationError, match="is not an edge type"):
        gb.add_reversed_edges(graph, [("b", "a")])


def test_add_reversed_edges_rel_collision():
    graph = hetero_graph_two_relations()
    with pytest.raises(gb.GraphValidationError, match="already exists"):
        gb.add_reversed_edges(graph, rel="back")  # both (a, b, *) would reverse to (b, a, back)
    assert len(gb.add_reversed_edges(graph).edge_types) == 4


def hetero_graph_two_relations():
    one = torch.tensor([1])
    e = {EdgeType("a", "b", "x"): torch.tensor([0]), EdgeType("a", "b", "y"): torch.tensor([0])}
    return gb.HeteroGraphsTuple(
        nodes={"a": torch.ones(1, 1), "b": torch.ones(1, 1)},
        n_node={"a": one, "b": one},
        edges={k: torch.ones(1, 1) for k in e},
        senders=e,
        receivers=e,
        n_edge={k: one for k in e},
    )


def test_from_homogeneous():
    graph = corner_case_batch()
    h = gb.from_homogeneous(graph, node_type="n", edge_type=("n", "n", "r"))
    assert h.node_types == ("n",) and h.edge_types == (EdgeType("n", "n", "r"),)
    assert h.nodes["n"] is graph.nodes and h.globals is graph.globals
    assert_graphs_equal(gb.get_graph(h, 3), gb.from_homogeneous(gb.get_graph(graph, 3), "n", ("n", "n", "r")))
    with pytest.raises(gb.GraphValidationError, match="edge_type: expected both ends"):
        gb.from_homogeneous(graph, node_type="n", edge_type=("n", "m"))


# ----------------------------------------------------------------------------- reducer table in hetero blocks


def _max_by_loop(values, index, num_segments):
    out = values.new_zeros((num_segments,) + tuple(values.shape[1:]))
    for segment in range(num_segments):
        rows = values[index == segment]
        if rows.shape[0]:
            out[segment] = rows.amax(0)
    return out


def test_type_combine_accepts_a_reducer_callable_and_rejects_unknown_names():
    graph = hetero_corner_case_batch()
    widths = {t: 4 for t in graph.node_types}
    encoded = gb.HeteroGraphIndependent(
        edge_models={et: torch.nn.LazyLinear(4) for et in graph.edge_types},
        node_models={t: torch.nn.LazyLinear(widths[t]) for t in graph.node_types},
    )(graph)
    models = {t: identity for t in graph.node_types}
    builtin = gb.HeteroNodeBlock(models, reducer="sum", type_combine="max")(encoded)
    custom = gb.HeteroNodeBlock(models, reducer="sum", type_combine=_max_by_loop)(encoded)
    for t in graph.node_types:
        torch.testing.assert_close(custom.nodes[t], builtin.nodes[t])
    for name in ("median", "cat"):
        with pytest.raises(ValueError, match="type_combine: expected one of"):
            gb.HeteroNodeBlock(models, type_combine=name)
        block = gb.HeteroNodeBlock(models, type_combine="sum")
        block.type_combine = name
        with pytest.raises(ValueError, match="type_combine: expected one of"):
            block(encoded)
