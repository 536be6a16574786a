"""graph_nets' standard modules, concat_features, EncodeProcessDecode and Stack(return_all=True)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from torch import nn

import graphblocks as gb
from graphblocks.testing import (
    assert_batch_consistent,
    assert_graphs_close,
    assert_graphs_equal,
    assert_permutation_equivariant,
    corner_case_batch,
    graphs_tuples,
    hetero_corner_case_batch,
)

SETTINGS = settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FN, FE, FG = 3, 2, 2


def mlp(out: int) -> gb.MLP:
    return gb.MLP([6], out, activation="tanh")


def interaction_network(reducer="sum"):
    return gb.InteractionNetwork(mlp(4), mlp(5), reducer=reducer)


def relation_network(reducer="sum"):
    return gb.RelationNetwork(mlp(4), mlp(3), reducer=reducer)


def deep_sets(reducer="sum"):
    return gb.DeepSets(mlp(4), mlp(3), reducer=reducer)


def comm_net(reducer="sum"):
    return gb.CommNet(mlp(4), mlp(5), mlp(6), reducer=reducer)


def epd_demo():
    return gb.EncodeProcessDecode.from_mlps(2, 3, 1, latent_size=8, num_processing_steps=3)


def epd_without_globals():
    encoder = gb.GraphIndependent(mlp(4), mlp(4))
    core = gb.InteractionNetwork(mlp(4), mlp(4), reducer="mean")
    decoder = gb.GraphIndependent(node_model=mlp(2))
    return gb.EncodeProcessDecode(encoder, core, decoder, num_processing_steps=2)


# (factory, which fields a drawn graph must have): the others are drawn present or absent, so a
# module that read a field it should not would fail on None.
MODULES = {
    "InteractionNetwork": (interaction_network, {"with_globals": None}),
    "RelationNetwork": (relation_network, {"with_edges": None, "with_globals": None}),
    "DeepSets": (deep_sets, {"with_edges": None}),
    "CommNet": (comm_net, {"with_edges": None, "with_globals": None}),
    "EncodeProcessDecode": (epd_demo, {}),
    "EncodeProcessDecode(no globals)": (epd_without_globals, {"with_globals": None}),
}


def check_properties(module, graph):
    assert_permutation_equivariant(module, graph, graphs=True)
    assert_batch_consistent(module, graph)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_modules_on_corner_cases(name):
    torch.manual_seed(0)
    make, _ = MODULES[name]
    check_properties(make(), corner_case_batch())


@pytest.mark.parametrize("name", sorted(MODULES))
def test_modules_on_drawn_graphs(name):
    make, fields = MODULES[name]

    @SETTINGS
    @given(graphs_tuples(max_graphs=3, max_nodes=4, max_edges=6, node_size=FN, edge_size=FE, global_size=FG, **fields))
    def check(graph):
        torch.manual_seed(0)
        check_properties(make(), graph)

    check()


@pytest.mark.parametrize("reducer", ["sum", "max"])
def test_modules_pass_the_reducer_to_their_blocks(reducer):
    assert interaction_network(reducer).node_block.reducer == reducer
    assert relation_network(reducer).global_block.reducer == reducer
    assert deep_sets(reducer).global_block.reducer == reducer
    assert comm_net(reducer).node_block.reducer == reducer


def test_modules_accept_a_callable_reducer_when_the_blocks_do():
    def total(values, index, num_segments):
        return values.new_zeros((num_segments,) + tuple(values.shape[1:])).index_add_(0, index, values)

    try:
        gb.NodeBlock(nn.Identity(), reducer=total)
    except (TypeError, ValueError):
        pytest.skip("the blocks of this checkout take reducer names only")
    graph = corner_case_batch(dtype=torch.float64)
    for make in (interaction_network, relation_network, deep_sets, comm_net):
        torch.manual_seed(0)
        by_name = make("sum").double()
        by_callable = make(total).double()
        by_name(graph)
        by_callable(graph)  # materialize the lazy layers, then share the weights
        by_callable.load_state_dict(by_name.state_dict())
        assert_graphs_close(by_callable(graph), by_name(graph))


# ----------------------------------------------------------------------------- the equations, by hand


def tiny_graph() -> gb.GraphsTuple:
    """Two graphs: 0 -> 1, 0 -> 1 (a multi-edge), 2 -> 1, 1 -> 2 on 3 nodes; and 2 nodes, no edges."""
    gen = torch.Generator().manual_seed(7)
    return gb.GraphsTuple(
        nodes=torch.randn(5, FN, generator=gen, dtype=torch.float64),
        edges=torch.randn(4, FE, generator=gen, dtype=torch.float64),
        senders=torch.tensor([0, 0, 2, 1]),
        receivers=torch.tensor([1, 1, 1, 2]),
        globals=torch.randn(2, FG, generator=gen, dtype=torch.float64),
        n_node=torch.tensor([3, 2]),
        n_edge=torch.tensor([4, 0]),
    ).validate()


NODE_GRAPH = [0, 0, 0, 1, 1]
EDGE_GRAPH = [0, 0, 0, 0]


def reduce_rows(rows, width, reducer, like):
    """The reduction of a list of ``[F]`` rows, 0 for an empty list."""
    if not rows:
        return like.new_zeros(width)
    stacked = torch.stack(rows)
    return {"sum": stacked.sum(0), "mean": stacked.mean(0), "max": stacked.max(0).values}[reducer]


def row(model, *inputs):
    """``model`` on one concatenated input row."""
    return model(torch.cat(inputs)[None])[0]


def materialized(module, graph):
    module.double()
    module(graph)  # infers the lazy widths
    return module


@pytest.mark.parametrize("reducer", ["sum", "mean", "max"])
def test_interaction_network_equation(reducer):
    graph = tiny_graph()
    net = materialized(interaction_network(reducer), graph)
    v, e, s, r = graph.nodes, graph.edges, graph.senders.tolist(), graph.receivers.tolist()
    phi_e, phi_v = net.edge_block.model, net.node_block.model
    new_e = [row(phi_e, e[k], v[r[k]], v[s[k]]) for k in range(len(s))]
    new_v = [
        row(phi_v, v[i], reduce_rows([new_e[k] for k in range(len(s)) if r[k] == i], 4, reducer, v)) for i in range(5)
    ]
    out = net(graph)
    torch.testing.assert_close(out.edges, torch.stack(new_e))
    torch.testing.assert_close(out.nodes, torch.stack(new_v))
    assert out.globals is graph.globals


@pytest.mark.parametrize("reducer", ["sum", "mean", "max"])
def test_relation_network_equation(reducer):
    graph = tiny_graph()
    net = materialized(relation_network(reducer), graph)
    v, s, r = graph.nodes, graph.senders.tolist(), graph.receivers.tolist()
    phi_e, phi_u = net.edge_block.model, net.global_block.model
    m = [row(phi_e, v[r[k]], v[s[k]]) for k in range(len(s))]
    new_u = [
        row(phi_u, reduce_rows([m[k] for k in range(len(s)) if EDGE_GRAPH[k] == g], 4, reducer, v)) for g in range(2)
    ]
    out = net(graph)
    torch.testing.assert_close(out.globals, torch.stack(new_u))
    assert out.nodes is graph.nodes and out.edges is graph.edges
    # Edge features are not read: dropping them changes nothing.
    torch.testing.assert_close(net(graph.replace(edges=None, globals=None)).globals, out.globals)


@pytest.mark.parametrize("reducer", ["sum", "mean", "max"])
def test_deep_sets_equation(reducer):
    graph = tiny_graph()
    net = materialized(deep_sets(reducer), graph)
    v, u = graph.nodes, graph.globals
    phi_v, phi_u = net.node_block.model, net.global_block.model
    new_v = [row(phi_v, v[i], u[NODE_GRAPH[i]]) for i in range(5)]
    new_u = [
        row(phi_u, reduce_rows([new_v[i] for i in range(5) if NODE_GRAPH[i] == g], 4, reducer, v)) for g in range(2)
    ]
    out = net(graph)
    torch.testing.assert_close(out.nodes, torch.stack(new_v))
    torch.testing.assert_close(out.globals, torch.stack(new_u))
    assert out.edges is graph.edges


@pytest.mark.parametrize("reducer", ["sum", "mean", "max"])
def test_comm_net_equation(reducer):
    graph = tiny_graph()
    net = materialized(comm_net(reducer), graph)
    v, s, r = graph.nodes, graph.senders.tolist(), graph.receivers.tolist()
    phi_e, phi_enc, phi_v = net.edge_block.model, net.node_encoder_block.model, net.node_block.model
    m = [row(phi_e, v[s[k]]) for k in range(len(s))]
    new_v = [
        row(phi_v, row(phi_enc, v[i]), reduce_rows([m[k] for k in range(len(s)) if r[k] == i], 4, reducer, v))
        for i in range(5)
    ]
    out = net(graph)
    torch.testing.assert_close(out.nodes, torch.stack(new_v))
    assert out.edges is graph.edges and out.globals is graph.globals


def test_module_errors_name_the_missing_field():
    graph = tiny_graph()
    with pytest.raises(gb.GraphValidationError, match="globals"):
        deep_sets()(graph.replace(globals=None))
    with pytest.raises(gb.GraphValidationError, match="edges"):
        interaction_network()(graph.replace(edges=None))
    with pytest.raises(gb.GraphValidationError, match="nodes"):
        comm_net()(graph.replace(nodes=None))


# ----------------------------------------------------------------------------- concat_features


def test_concat_features_concatenates_every_present_field():
    a = corner_case_batch(seed=1)
    b = corner_case_batch(seed=2, node_size=4).replace(globals=None).replace(globals=a.globals * 2)
    out = gb.concat_features([a, b])
    assert torch.equal(out.nodes, torch.cat([a.nodes, b.nodes], 1))
    assert torch.equal(out.edges, torch.cat([a.edges, b.edges], 1))
    assert torch.equal(out.globals, torch.cat([a.globals, b.globals], 1))
    assert out.senders is a.senders and torch.equal(out.n_node, a.n_node)
    assert gb.concat_features([a]).nodes is a.nodes
    none = gb.concat_features([a.replace(globals=None), b.replace(globals=None)])
    assert none.globals is None


def test_concat_features_errors():
    a = corner_case_batch()
    with pytest.raises(ValueError, match="globals: concat_features needs the field in every graph or in none"):
        gb.concat_features([a, a.replace(globals=None)])
    other = tiny_graph().to(torch.float32)
    with pytest.raises(ValueError, match="globals: concat_features needs graphs of the same structure"):
        gb.concat_features([a, other])
    with pytest.raises(ValueError, match="graphs: concat_features needs at least one graph"):
        gb.concat_features([])
    with pytest.raises(TypeError, match="graphs: expected containers of one kind"):
        gb.concat_features([a, hetero_corner_case_batch()])
    h = hetero_corner_case_batch()
    with pytest.raises(ValueError, match="same node and edge types"):
        gb.concat_features([h, gb.from_homogeneous(a)])


def test_concat_features_on_hetero_graphs():
    h = hetero_corner_case_batch()
    out = gb.concat_features([h, h.map(lambda t: -t)])
    for t in h.node_types:
        assert torch.equal(out.nodes[t], torch.cat([h.nodes[t], -h.nodes[t]], 1))
    for et in h.edge_types:
        assert torch.equal(out.edges[et], torch.cat([h.edges[et], -h.edges[et]], 1))


# ----------------------------------------------------------------------------- EncodeProcessDecode


def test_encode_process_decode_follows_the_demo_loop():
    torch.manual_seed(0)
    graph = corner_case_batch(dtype=torch.float64)
    model = epd_demo().double()
    outputs = model(graph)
    assert len(outputs) == 3
    # The loop written out: the core gets [encoded, latent] on every field.
    encoded = model.encoder(graph)
    latent = encoded
    for out in outputs:
        core_input = graph.replace(
            nodes=torch.cat([encoded.nodes, latent.nodes], 1),
            edges=torch.cat([encoded.edges, latent.edges], 1),
            globals=torch.cat([encoded.globals, latent.globals], 1),
        )
        latent = model.core(core_input)
        assert_graphs_close(out, model.output_transform(model.decoder(latent)))
    assert (outputs[-1].edges.shape, outputs[-1].nodes.shape, outputs[-1].globals.shape) == ((6, 2), (9, 3), (4, 1))
    assert not torch.allclose(outputs[0].nodes, outputs[1].nodes)  # the steps differ


def test_encode_process_decode_last_only_and_step_override():
    torch.manual_seed(0)
    graph = corner_case_batch(dtype=torch.float64)
    model = epd_demo().double()
    every = model(graph, num_processing_steps=5)
    assert len(every) == 5
    model.return_all = False
    assert_graphs_equal(model(graph, num_processing_steps=5), every[-1])
    assert_graphs_equal(model(graph), every[2])  # the default of 3 steps
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="num_processing_steps: expected an int >= 1"):
            model(graph, num_processing_steps=bad)
    with pytest.raises(ValueError, match="num_processing_steps"):
        gb.EncodeProcessDecode(nn.Identity(), nn.Identity(), nn.Identity(), num_processing_steps=0)
    with pytest.raises(ValueError, match="global_output_size: needs use_globals=True"):
        gb.EncodeProcessDecode.from_mlps(global_output_size=1, use_globals=False)


def test_encode_process_decode_trains_every_parameter():
    torch.manual_seed(0)
    graph = corner_case_batch()
    model = epd_demo()
    model(graph)  # materialize the lazy layers before collecting parameters
    loss = sum(
        out.nodes.square().mean() + out.edges.square().mean() + out.globals.square().mean() for out in model(graph)
    )
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing


def test_encode_process_decode_on_hetero_graphs():
    torch.manual_seed(0)
    graph = hetero_corner_case_batch()
    edge_types = graph.edge_types
    encoder = gb.HeteroGraphIndependent(
        node_models={t: mlp(4) for t in graph.node_types}, edge_models={et: mlp(4) for et in edge_types}
    )
    core = gb.HeteroGraphNetwork({et: mlp(4) for et in edge_types}, {t: mlp(4) for t in graph.node_types})
    decoder = gb.HeteroGraphIndependent(node_models={"a": mlp(2)})
    model = gb.EncodeProcessDecode(encoder, core, decoder, num_processing_steps=2)
    assert_permutation_equivariant(model, graph, graphs=True)
    assert_batch_consistent(model, graph)
    assert model(graph)[-1].nodes["a"].shape == (6, 2)


# ----------------------------------------------------------------------------- Stack(return_all=True)


def hop():
    return gb.GraphNetwork(mlp(FE), mlp(FN), reducer="mean")


@pytest.mark.parametrize("shared", [False, True])
def test_stack_return_all_gives_every_hop(shared):
    torch.manual_seed(0)
    graph = corner_case_batch(dtype=torch.float64)
    stack = gb.Stack.from_factory(hop, num_hops=3, shared=shared, return_all=True).double()
    outputs = stack(graph)
    assert isinstance(outputs, list) and len(outputs) == 3
    # Hop by hop with the same blocks: each output is the residual hop on the previous one.
    previous = graph
    for h, out in enumerate(outputs):
        block = stack.blocks[0] if shared else stack.blocks[h]
        previous = gb.residual_add(block(previous), previous)
        assert_graphs_close(out, previous)
    stack.return_all = False
    assert_graphs_equal(stack(graph), outputs[-1])
    check_properties(gb.Stack.from_factory(hop, num_hops=2, return_all=True), corner_case_batch())
    assert gb.Stack([], return_all=True)(graph) == []
