"""AttentionBlock, GAT, HeteroAttentionBlock and SelfAttention against per-node loops."""

from __future__ import annotations

import itertools

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch import nn

import graphblocks as gb
from graphblocks import EdgeType
from graphblocks.testing import (
    HETERO_CORNER_EDGE_TYPES,
    assert_batch_consistent,
    assert_permutation_equivariant,
    corner_case_batch,
    graphs_tuples,
    hetero_corner_case_batch,
    hetero_graphs_tuples,
)

SETTINGS = settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FN, FE, FG = 3, 2, 2
F64 = torch.float64
EDGE_PARTS = ("edges", "receiver_nodes", "sender_nodes", "globals")

graphs64 = graphs_tuples(max_graphs=3, max_nodes=5, max_edges=8, node_size=FN, edge_size=FE, global_size=FG, dtype=F64)


def mlp(out, dtype=F64):
    return gb.MLP([6], out, activation="tanh").to(dtype)


def seeded(seed=0):
    torch.manual_seed(seed)


def check_properties(module, graph, **kwargs):
    module.eval()
    assert_permutation_equivariant(module, graph, graphs=True, **kwargs)
    assert_batch_consistent(module, graph, **kwargs)


# ----------------------------------------------------------------------------- references (per-node loops)


def edge_input(graph, use):
    """The plain concatenated ``[E, width]`` input of an edge model, parts in EDGE_PARTS order."""
    pieces = {
        "edges": lambda: graph.edges,
        "receiver_nodes": lambda: graph.nodes[graph.receivers],
        "sender_nodes": lambda: graph.nodes[graph.senders],
        "globals": lambda: graph.globals[graph.edge_graph_index()],
    }
    return torch.cat([pieces[p]() for p in EDGE_PARTS if use[p]], dim=-1)


def reference_attended(receivers, num_nodes, logits, values, head_combine):
    """``[N, H*F]`` or ``[N, F]``: for each node, softmax over its in-edges, weighted sum of values."""
    H, F_ = values.shape[1:]
    rows = []
    for i in range(num_nodes):
        in_edges = [k for k in range(len(receivers)) if int(receivers[k]) == i]
        acc = values.new_zeros(H, F_)
        if in_edges:
            weights = torch.softmax(logits[in_edges], dim=0)  # [deg, H]
            for w, k in zip(weights, in_edges):
                acc = acc + w.unsqueeze(-1) * values[k]
        rows.append(acc.reshape(-1) if head_combine == "concat" else acc.mean(0))
    width = H * F_ if head_combine == "concat" else F_
    return torch.stack(rows) if rows else values.new_zeros(0, width)


def block_flags(logit_use, value_use):
    return {**{f"use_{p}": logit_use[p] for p in EDGE_PARTS}, **{f"value_use_{p}": value_use[p] for p in EDGE_PARTS}}


def flags_strategy():
    return st.fixed_dictionaries({p: st.booleans() for p in EDGE_PARTS}).filter(lambda f: any(f.values()))


# ----------------------------------------------------------------------------- AttentionBlock: math


@SETTINGS
@given(
    graphs64,
    flags_strategy(),
    flags_strategy(),
    st.sampled_from(["concat", "mean"]),
    st.sampled_from([1, 3]),
    st.booleans(),
)
def test_attention_block_matches_a_per_node_loop(graph, logit_use, value_use, head_combine, heads, with_node_model):
    seeded()
    F_ = 2
    node_model = mlp(4) if with_node_model else None
    block = gb.AttentionBlock(
        mlp(heads),
        mlp(heads * F_),
        node_model,
        num_heads=heads,
        head_combine=head_combine,
        node_use_globals=True,
        **block_flags(logit_use, value_use),
    )
    out = block(graph)
    logits = block.logit_model(edge_input(graph, logit_use))
    values = block.value_model(edge_input(graph, value_use)).view(-1, heads, F_)
    attended = reference_attended(graph.receivers, graph.num_nodes, logits, values, head_combine)
    if with_node_model:
        expected = node_model(torch.cat([graph.nodes, attended, graph.globals[graph.node_graph_index()]], -1))
    else:
        expected = attended
    torch.testing.assert_close(out.nodes, expected, rtol=1e-10, atol=1e-12)
    assert out.edges is graph.edges and out.globals is graph.globals


def test_attention_weights_sum_to_one_over_each_in_neighbourhood_and_lonely_nodes_get_zero():
    seeded()
    graph = corner_case_batch(F64)
    block = gb.AttentionBlock(mlp(2), mlp(4), num_heads=2)
    weights = block.attention_weights(graph)
    in_degree = torch.bincount(graph.receivers, minlength=graph.num_nodes)
    totals = gb.aggregate(weights, graph.receivers, graph.num_nodes, "sum")
    expected = (in_degree > 0).to(F64).unsqueeze(-1).expand(-1, 2)
    torch.testing.assert_close(totals, expected, rtol=0, atol=1e-12)
    assert (weights > 0).all() and (weights <= 1).all()
    nodes = block(graph).nodes
    assert (in_degree == 0).sum() == 5  # graph 1 (3 nodes), nodes 4 and 8 of graph 3
    assert nodes[in_degree == 0].abs().sum() == 0
    assert nodes[in_degree > 0].abs().sum() > 0


def test_three_dimensional_values_equal_flat_values():
    seeded()
    graph = corner_case_batch(F64)
    values = mlp(6)
    flat = gb.AttentionBlock(mlp(2), values, num_heads=2)
    split = gb.AttentionBlock(flat.logit_model, lambda x: values(x).view(-1, 2, 3), num_heads=2)
    torch.testing.assert_close(split(graph).nodes, flat(graph).nodes, rtol=0, atol=0)


def test_minus_inf_logits_mask_edges_and_a_fully_masked_node_gets_zero():
    graph = corner_case_batch(F64)
    masked = torch.tensor([False, True, False, True, False, False])  # edges 1 and 3: 4->5 and 5->6

    def logits(x):
        return torch.where(masked.unsqueeze(-1), torch.tensor(float("-inf"), dtype=F64), x[:, :1])

    block = gb.AttentionBlock(
        logits, lambda x: x, num_heads=1, use_edges=True, use_receiver_nodes=False, use_sender_nodes=False
    )
    weights = block.attention_weights(graph)
    assert weights[masked].abs().sum() == 0
    nodes = block(graph).nodes
    assert torch.isfinite(nodes).all()
    assert nodes[6].abs().sum() == 0  # node 6 receives only the masked edge 3
    torch.testing.assert_close(nodes[5], (weights[[2, 4]] * graph.nodes[[4, 6]]).sum(0))


def test_forward_parts_path_is_used_and_equals_the_plain_path():
    seeded()
    graph = corner_case_batch(F64)
    logit_mlp, value_mlp, node_mlp = mlp(2), mlp(6), mlp(3)
    fast = gb.AttentionBlock(logit_mlp, value_mlp, node_mlp, num_heads=2, value_use_receiver_nodes=True)
    plain = gb.AttentionBlock(
        lambda x: logit_mlp(x),
        lambda x: value_mlp(x),
        lambda x: node_mlp(x),
        num_heads=2,
        value_use_receiver_nodes=True,
    )
    calls = []
    for model in (logit_mlp, value_mlp, node_mlp):
        original = model.forward_parts
        model.forward_parts = lambda parts, original=original: calls.append(len(parts)) or original(parts)
    out = fast(graph).nodes
    assert calls == [3, 2, 2]  # logits [e, v_r, v_s], values [v_r, v_s], node [v, attended]
    torch.testing.assert_close(out, plain(graph).nodes, rtol=1e-10, atol=1e-12)


def test_gradients_are_finite_and_reach_every_model():
    seeded()
    graph = corner_case_batch(F64)
    block = gb.AttentionBlock(mlp(2), mlp(4), mlp(3), num_heads=2, use_globals=True, node_use_globals=True)
    nodes = graph.nodes.clone().requires_grad_()
    block(graph.replace(nodes=nodes)).nodes.square().sum().backward()
    assert torch.isfinite(nodes.grad).all() and nodes.grad.abs().sum() > 0
    for name, p in block.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_attention_dropout_only_in_training_mode():
    seeded()
    graph = corner_case_batch(F64)
    block = gb.AttentionBlock(mlp(2), mlp(4), num_heads=2, attention_dropout=0.5)
    no_dropout = gb.AttentionBlock(block.logit_model, block.value_model, num_heads=2)
    block.eval()
    torch.testing.assert_close(block(graph).nodes, no_dropout(graph).nodes, rtol=0, atol=0)
    block.train()
    torch.manual_seed(1)
    assert not torch.allclose(block(graph).nodes, no_dropout(graph).nodes)


# ----------------------------------------------------------------------------- AttentionBlock: properties


@pytest.mark.parametrize("head_combine", ["concat", "mean"])
def test_attention_block_properties_on_corner_cases(head_combine):
    seeded()
    for dtype in (torch.float32, F64):
        block = gb.AttentionBlock(
            mlp(2, dtype),
            mlp(6, dtype),
            mlp(3, dtype),
            num_heads=2,
            head_combine=head_combine,
            use_globals=True,
            value_use_edges=True,
            node_use_globals=True,
        )
        check_properties(block, corner_case_batch(dtype))


@SETTINGS
@given(graphs_tuples(max_graphs=3, max_nodes=5, max_edges=8, node_size=FN, edge_size=FE, global_size=FG))
def test_attention_block_properties_on_drawn_graphs(graph):
    seeded()
    block = gb.AttentionBlock(mlp(3, torch.float32), mlp(6, torch.float32), mlp(2, torch.float32), num_heads=3)
    check_properties(block, graph)


def test_attention_block_in_a_residual_stack():
    seeded()
    latent = 4
    graph = corner_case_batch(F64, node_size=latent)
    stack = gb.Stack.from_factory(
        lambda: gb.AttentionBlock(mlp(2), mlp(2 * 3), mlp(latent), num_heads=2), num_hops=2, residual=True
    )
    out = stack(graph)
    hop1 = gb.residual_add(stack.blocks[0](graph), graph)
    expected = gb.residual_add(stack.blocks[1](hop1), hop1)
    torch.testing.assert_close(out.nodes, expected.nodes, rtol=0, atol=0)
    assert not torch.allclose(out.nodes, hop1.nodes)
    check_properties(stack, graph)


# ----------------------------------------------------------------------------- AttentionBlock: errors


def test_attention_block_errors_name_the_argument():
    graph = corner_case_batch(F64)
    with pytest.raises(ValueError, match=r"^num_heads: expected a positive int, got 0$"):
        gb.AttentionBlock(mlp(1), mlp(1), num_heads=0)
    with pytest.raises(ValueError, match=r"^head_combine: expected one of \['concat', 'mean'\], got 'sum'$"):
        gb.AttentionBlock(mlp(1), mlp(1), head_combine="sum")
    with pytest.raises(ValueError, match=r"^attention_dropout: expected a probability in \[0, 1\), got 1.0$"):
        gb.AttentionBlock(mlp(1), mlp(1), attention_dropout=1.0)
    with pytest.raises(ValueError, match=r"every use_\* flag is False; the logit model"):
        gb.AttentionBlock(mlp(1), mlp(1), use_edges=False, use_receiver_nodes=False, use_sender_nodes=False)
    with pytest.raises(ValueError, match=r"every value_use_\* flag is False; the value model"):
        gb.AttentionBlock(mlp(1), mlp(1), value_use_sender_nodes=False)
    with pytest.raises(
        gb.GraphValidationError,
        match=r"^logit_model: expected logits of shape \[6, 2\] "
        r"\(edges, num_heads\), got \(6, 3\)$",
    ):
        gb.AttentionBlock(mlp(3), mlp(4), num_heads=2)(graph)
    with pytest.raises(
        gb.GraphValidationError,
        match=r"^value_model: expected values of shape \[6, 2 \* F\] or "
        r"\[6, 2, F\] \(edges, num_heads=2\), got \(6, 5\)$",
    ):
        gb.AttentionBlock(mlp(2), mlp(5), num_heads=2)(graph)
    with pytest.raises(gb.GraphValidationError, match=r"^edges: AttentionBlock\(use_edges=True\) needs graph.edges"):
        gb.AttentionBlock(mlp(1), mlp(1))(graph.replace(edges=None))
    with pytest.raises(gb.GraphValidationError, match=r"^globals: AttentionBlock\(value_use_globals=True\) needs"):
        gb.AttentionBlock(mlp(1), mlp(1), value_use_globals=True)(graph.replace(globals=None))
    with pytest.raises(gb.GraphValidationError, match=r"^globals: AttentionBlock\(node_use_globals=True\) needs"):
        gb.AttentionBlock(mlp(1), mlp(1), mlp(1), node_use_globals=True)(graph.replace(globals=None))


# ----------------------------------------------------------------------------- GAT


def pyg_gat(gat, version, heads, out_size, head_combine, add_self_loops):
    """The PyG layer with ``gat``'s weights copied in."""
    from torch_geometric.nn import GATConv, GATv2Conv

    concat = head_combine == "concat"
    HF = heads * out_size
    weight = gat.project.weight
    if version == 1:
        layer = GATConv(FN, out_size, heads=heads, concat=concat, add_self_loops=add_self_loops).double()
        with torch.no_grad():
            layer.lin.weight.copy_(weight)
            layer.att_src.copy_(gat.logits.att_src.unsqueeze(0))
            layer.att_dst.copy_(gat.logits.att_dst.unsqueeze(0))
            layer.bias.copy_(gat.bias)
        return layer
    layer = GATv2Conv(FN, out_size, heads=heads, concat=concat, add_self_loops=add_self_loops).double()
    with torch.no_grad():
        layer.lin_l.weight.copy_(weight[:HF])  # source projection z
        layer.lin_r.weight.copy_(weight[HF:])  # target projection t
        layer.lin_l.bias.zero_()
        layer.lin_r.bias.zero_()
        layer.att.copy_(gat.logits.att.unsqueeze(0))
        layer.bias.copy_(gat.bias)
    return layer


@pytest.mark.parametrize(
    "version, head_combine, add_self_loops", list(itertools.product([1, 2], ["concat", "mean"], [True, False]))
)
def test_gat_equals_pyg(version, head_combine, add_self_loops):
    pytest.importorskip("torch_geometric")
    seeded()
    heads, out_size = 3, 2
    gat = gb.GAT(
        out_size, heads, in_size=FN, version=version, head_combine=head_combine, add_self_loops=add_self_loops
    ).double()
    with torch.no_grad():
        gat.bias.normal_()
    graph = corner_case_batch(F64)
    if add_self_loops:  # PyG replaces existing self loops, graphblocks adds one besides them: drop them first
        keep = graph.senders != graph.receivers
        graph = gb.GraphsTuple(
            nodes=graph.nodes,
            edges=None,
            senders=graph.senders[keep],
            receivers=graph.receivers[keep],
            globals=None,
            n_node=graph.n_node,
            n_edge=torch.tensor([0, 0, 0, 4]),
        )
    expected = pyg_gat(gat, version, heads, out_size, head_combine, add_self_loops)(
        graph.nodes, torch.stack([graph.senders, graph.receivers])
    )
    torch.testing.assert_close(gat(graph).nodes, expected, rtol=1e-10, atol=1e-12)


@SETTINGS
@given(graphs64, st.sampled_from([1, 2]), st.booleans())
def test_gat_matches_its_equations_per_node(graph, version, add_self_loops):
    seeded()
    heads, out_size = 2, 3
    gat = gb.GAT(out_size, heads, version=version, add_self_loops=add_self_loops, negative_slope=0.1).double()
    out = gat(graph).nodes
    if graph.nodes.shape[0] == 0:
        assert out.shape == (0, heads * out_size)
        return
    projected = gat.project(graph.nodes)
    z = projected[:, : heads * out_size].view(-1, heads, out_size)
    senders, receivers = graph.senders, graph.receivers
    if add_self_loops:
        loops = torch.arange(graph.num_nodes)
        senders, receivers = torch.cat([senders, loops]), torch.cat([receivers, loops])
    if version == 1:
        score = (z[receivers] * gat.logits.att_dst).sum(-1) + (z[senders] * gat.logits.att_src).sum(-1)
        logits = torch.nn.functional.leaky_relu(score, 0.1)
    else:
        t = projected[:, heads * out_size :].view(-1, heads, out_size)
        logits = (torch.nn.functional.leaky_relu(t[receivers] + z[senders], 0.1) * gat.logits.att).sum(-1)
    expected = reference_attended(receivers, graph.num_nodes, logits, z[senders], "concat") + gat.bias
    torch.testing.assert_close(out, expected, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("version", [1, 2])
def test_gat_logits_on_the_concatenation_equal_the_parts_path(version):
    seeded()
    heads, size = 2, 3
    logits = gb.attention.GATLogits(heads, size, version).double()
    graph = corner_case_batch(F64)
    nodes = torch.randn(graph.num_nodes, heads * size * version, dtype=F64)
    fast = logits.forward_parts([(nodes, graph.receivers), (nodes, graph.senders)])
    plain = logits(torch.cat([nodes[graph.receivers], nodes[graph.senders]], -1))
    assert fast.shape == (graph.num_edges, heads)
    torch.testing.assert_close(fast, plain, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("add_self_loops", [True, False])
def test_gat_properties_and_weights(version, add_self_loops):
    seeded()
    gat = gb.GAT(3, num_heads=2, version=version, head_combine="mean", add_self_loops=add_self_loops)
    graph = corner_case_batch()
    check_properties(gat, graph)
    weights = gat.attention_weights(graph)
    loops = graph.num_nodes if add_self_loops else 0
    assert weights.shape == (graph.num_edges + loops, 2)
    receivers = graph.receivers if not add_self_loops else torch.cat([graph.receivers, torch.arange(graph.num_nodes)])
    totals = gb.aggregate(weights, receivers, graph.num_nodes, "sum")
    in_degree = torch.bincount(receivers, minlength=graph.num_nodes)
    torch.testing.assert_close(totals, (in_degree > 0).float().unsqueeze(-1).expand(-1, 2), rtol=0, atol=1e-6)
    out = gat(graph).nodes
    lonely = in_degree == 0
    assert bool(lonely.any()) != add_self_loops
    torch.testing.assert_close(out[lonely], gat.bias.expand(int(lonely.sum()), -1))  # attended 0, plus bias
    gat.train()
    nodes = graph.nodes.clone().requires_grad_()
    gat(graph.replace(nodes=nodes)).nodes.sum().backward()
    assert torch.isfinite(nodes.grad).all()
    assert all(torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0 for p in gat.parameters())


@SETTINGS
@given(graphs_tuples(max_graphs=3, max_nodes=5, max_edges=8, node_size=FN, edge_size=None, global_size=None))
def test_gat_properties_on_drawn_graphs(graph):
    seeded()
    check_properties(gb.GAT(2, num_heads=2, in_size=FN, version=2), graph)


def test_gat_keeps_edges_and_globals_and_checks_its_input():
    seeded()
    graph = corner_case_batch()
    gat = gb.GAT(2, num_heads=2, in_size=FN)
    out = gat(graph)
    assert out.edges is graph.edges and out.globals is graph.globals and out.nodes.shape == (9, 4)
    with pytest.raises(gb.GraphValidationError, match=r"^nodes: GAT expected 3 features per node \(in_size\), got 4$"):
        gat(corner_case_batch(node_size=4))
    with pytest.raises(gb.GraphValidationError, match=r"^nodes: GAT needs graph.nodes, got None$"):
        gat(graph.replace(nodes=None))
    with pytest.raises(ValueError, match=r"^version: expected 1 \(GAT\) or 2 \(GATv2\), got 3$"):
        gb.GAT(2, version=3)
    with pytest.raises(ValueError, match=r"^num_heads: expected a positive int, got 0$"):
        gb.GAT(2, num_heads=0)
    with pytest.raises(ValueError, match=r"^out_size: expected a positive int, got -1$"):
        gb.GAT(-1)
    lazy = gb.GAT(2)
    lazy(graph)  # width inferred at the first call, then checked
    with pytest.raises(gb.GraphValidationError, match=r"^nodes: GAT expected 3 features"):
        lazy(corner_case_batch(node_size=5))


# ----------------------------------------------------------------------------- HeteroAttentionBlock


def hetero_block(edge_types, heads=2, F_=3, node_models=None, dtype=F64, **flags):
    return gb.HeteroAttentionBlock(
        {et: mlp(heads, dtype) for et in edge_types},
        {et: mlp(heads * F_, dtype) for et in edge_types},
        node_models,
        num_heads=heads,
        **flags,
    )


def hetero_edge_input(graph, et, use):
    pieces = {
        "edges": lambda: graph.edges[et],
        "receiver_nodes": lambda: graph.nodes[et.dst][graph.receivers[et]],
        "sender_nodes": lambda: graph.nodes[et.src][graph.senders[et]],
        "globals": lambda: graph.globals[graph.edge_graph_index(et)],
    }
    return torch.cat([pieces[p]() for p in EDGE_PARTS if use[p]], dim=-1)


def reference_hetero(block, graph, logit_use, value_use, heads, F_):
    """{node_type: [N_t, H*F]}: per node, one softmax over its in-edges of every edge type."""
    out = {}
    for t in sorted({et.dst for et in block._keys}):
        incoming = sorted(et for et in block._keys if et.dst == t)
        logits = torch.cat(
            [block.logit_models[block._keys[et]](hetero_edge_input(graph, et, logit_use)) for et in incoming]
        )
        values = torch.cat(
            [block.value_models[block._keys[et]](hetero_edge_input(graph, et, value_use)) for et in incoming]
        ).view(-1, heads, F_)
        receivers = torch.cat([graph.receivers[et] for et in incoming])
        out[t] = reference_attended(receivers, graph.num_nodes[t], logits, values, "concat")
    return out


@SETTINGS
@given(
    hetero_graphs_tuples(
        max_graphs=3,
        max_nodes=4,
        max_edges=5,
        node_size=FN,
        edge_size=FE,
        global_size=FG,
        dtype=F64,
        send_only_type=True,
    ),
    flags_strategy(),
    flags_strategy(),
)
def test_hetero_attention_matches_a_per_node_loop_over_the_union_of_edge_types(graph, logit_use, value_use):
    seeded()
    block = hetero_block(graph.edge_types, **block_flags(logit_use, value_use))
    out = block(graph)
    expected = reference_hetero(block, graph, logit_use, value_use, 2, 3)
    for t in graph.node_types:
        if t in expected:
            torch.testing.assert_close(out.nodes[t], expected[t], rtol=1e-10, atol=1e-12)
        else:  # no edge type arrives (the send-only type): unchanged
            assert out.nodes[t] is graph.nodes[t]


def test_hetero_weights_sum_to_one_across_edge_types_per_receiving_node():
    seeded()
    graph = hetero_corner_case_batch(F64)
    block = hetero_block(HETERO_CORNER_EDGE_TYPES)
    weights = block.attention_weights(graph)
    assert set(weights) == set(HETERO_CORNER_EDGE_TYPES)
    for t in ("a", "b"):
        incoming = [et for et in HETERO_CORNER_EDGE_TYPES if et.dst == t]
        totals = sum(gb.aggregate(weights[et], graph.receivers[et], graph.num_nodes[t], "sum") for et in incoming)
        in_degree = sum(torch.bincount(graph.receivers[et], minlength=graph.num_nodes[t]) for et in incoming)
        torch.testing.assert_close(totals, (in_degree > 0).to(F64).unsqueeze(-1).expand(-1, 2), rtol=0, atol=1e-12)
    # node a[4] receives from both a->a and source->a: one softmax, so neither type's weights sum to 1 alone
    per_type = [
        float(weights[et][graph.receivers[et] == 4, 0].sum().detach())
        for et in (EdgeType("a", "a"), EdgeType("source", "a"))
    ]
    assert 0 < per_type[0] < 1 and 0 < per_type[1] < 1


def test_hetero_on_one_type_equals_the_homogeneous_block():
    seeded()
    graph = corner_case_batch(F64)
    homogeneous = gb.AttentionBlock(mlp(2), mlp(6), mlp(4), num_heads=2, use_globals=True, node_use_globals=True)
    et = EdgeType("node", "node")
    hetero = gb.HeteroAttentionBlock(
        {et: homogeneous.logit_model},
        {et: homogeneous.value_model},
        {"node": homogeneous.node_model},
        num_heads=2,
        use_globals=True,
        node_use_globals=True,
    )
    out = hetero(gb.from_homogeneous(graph))
    assert torch.equal(out.nodes["node"], homogeneous(graph).nodes)


def test_hetero_node_models_and_pass_through():
    seeded()
    graph = hetero_corner_case_batch(F64)
    block = hetero_block(HETERO_CORNER_EDGE_TYPES, node_models={"a": mlp(4), "source": mlp(5)}, node_use_globals=True)
    out = block(graph)
    attended = block._attended(graph, "a", sorted(et for et in HETERO_CORNER_EDGE_TYPES if et.dst == "a"))
    globals_a = graph.globals[graph.node_graph_index("a")]
    torch.testing.assert_close(
        out.nodes["a"], block.node_models["a"](torch.cat([graph.nodes["a"], attended, globals_a], -1))
    )
    # the send-only type has a node model but no arriving edge type: [nodes, globals]
    globals_s = graph.globals[graph.node_graph_index("source")]
    torch.testing.assert_close(
        out.nodes["source"], block.node_models["source"](torch.cat([graph.nodes["source"], globals_s], -1))
    )
    assert out.nodes["b"].shape == (3, 6)  # no node model: the attended values
    assert out.nodes["b"][[0, 2]].abs().sum() == 0  # b rows 0 and 2 receive no edge: 0
    assert out.nodes["b"][1].abs().sum() > 0
    only_aa = hetero_block([EdgeType("a", "a")])(graph)
    assert only_aa.nodes["b"] is graph.nodes["b"] and only_aa.nodes["source"] is graph.nodes["source"]


@pytest.mark.parametrize("head_combine", ["concat", "mean"])
def test_hetero_properties_on_corner_cases(head_combine):
    seeded()
    block = hetero_block(
        HETERO_CORNER_EDGE_TYPES,
        node_models={"a": mlp(3), "source": mlp(3)},
        use_globals=True,
        value_use_edges=True,
        head_combine=head_combine,
    )
    check_properties(block, hetero_corner_case_batch(F64))


@SETTINGS
@given(
    hetero_graphs_tuples(
        max_graphs=3, max_nodes=4, max_edges=5, node_size=FN, edge_size=FE, global_size=FG, send_only_type=True
    )
)
def test_hetero_properties_on_drawn_graphs(graph):
    seeded()
    check_properties(hetero_block(graph.edge_types, dtype=torch.float32), graph)


def test_hetero_attention_inside_a_stack_with_hetero_graph_networks():
    seeded()
    graph = hetero_corner_case_batch(F64)
    latent, types = 4, ("a", "b", "source")
    ets = HETERO_CORNER_EDGE_TYPES
    encoder = gb.HeteroGraphIndependent(
        edge_models={et: mlp(latent) for et in ets}, node_models={t: mlp(latent) for t in types}
    )

    def attention_hop():
        return hetero_block(ets, heads=2, F_=2, node_models={t: mlp(latent) for t in types})

    def network_hop():
        return gb.HeteroGraphNetwork({et: mlp(latent) for et in ets}, {t: mlp(latent) for t in types})

    model = nn.Sequential(encoder, gb.Stack([attention_hop(), network_hop(), attention_hop()], residual=True))
    out = model(graph)
    assert {t: tuple(v.shape) for t, v in out.nodes.items()} == {
        "a": (6, latent),
        "b": (3, latent),
        "source": (3, latent),
    }
    check_properties(model, graph)
    out.nodes["a"].sum().backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_hetero_errors_name_the_problem():
    graph = hetero_corner_case_batch(F64)
    aa, ab = EdgeType("a", "a"), EdgeType("a", "b")
    with pytest.raises(ValueError, match=r"^value_models: expected the edge types of logit_models"):
        gb.HeteroAttentionBlock({aa: mlp(1)}, {ab: mlp(1)})
    with pytest.raises(gb.GraphValidationError, match=r"^edge type a->to->c: HeteroAttentionBlock has models"):
        hetero_block([EdgeType("a", "c")])(graph)
    with pytest.raises(gb.GraphValidationError, match=r"^node type 'c': HeteroAttentionBlock has a node model"):
        hetero_block([aa], node_models={"c": mlp(1)})(graph)
    sa = EdgeType("source", "a")
    mixed = gb.HeteroAttentionBlock({aa: mlp(2), sa: mlp(2)}, {aa: mlp(4), sa: mlp(6)}, num_heads=2)
    with pytest.raises(
        gb.GraphValidationError,
        match=r"^value_models: the edge types into node type 'a' give "
        r"values of different widths \(a->to->a: 2 x 2, "
        r"source->to->a: 2 x 3\)",
    ):
        mixed(graph)
    with pytest.raises(gb.GraphValidationError, match=r"^logit_model\[a->to->a\]: expected logits of shape \[3, 2\]"):
        gb.HeteroAttentionBlock({aa: mlp(3)}, {aa: mlp(4)}, num_heads=2)(graph)
    with pytest.raises(gb.GraphValidationError, match=r"^nodes\['source'\]: HeteroAttentionBlock got no input"):
        hetero_block([aa], node_models={"source": mlp(1)}, node_use_nodes=False)(graph)
    with pytest.raises(gb.GraphValidationError, match=r"^edges\[a->to->a\]: HeteroAttentionBlock\(use_edges=True\)"):
        hetero_block([aa])(graph.replace(edges={**graph.edges, aa: None}))


# ----------------------------------------------------------------------------- SelfAttention


class ProjectedSelfAttention(nn.Module):
    """Queries, keys and values from linear maps of the nodes, then SelfAttention (for the property kit)."""

    def __init__(self, heads, key_size, value_size, scale, dtype=F64):
        super().__init__()
        self.heads, self.key_size, self.value_size = heads, key_size, value_size
        self.q = nn.Linear(FN, heads * key_size).to(dtype)
        self.k = nn.Linear(FN, heads * key_size).to(dtype)
        self.v = nn.Linear(FN, heads * value_size).to(dtype)
        self.attention = gb.SelfAttention(scale=scale)

    def forward(self, graph):
        N = graph.num_nodes
        values = self.v(graph.nodes).view(N, self.heads, self.value_size)
        keys = self.k(graph.nodes).view(N, self.heads, self.key_size)
        queries = self.q(graph.nodes).view(N, self.heads, self.key_size)
        return self.attention(values, keys, queries, graph)


@SETTINGS
@given(graphs64, st.booleans())
def test_self_attention_matches_a_per_node_loop(graph, scale):
    seeded()
    module = ProjectedSelfAttention(heads=2, key_size=3, value_size=4, scale=scale)
    out = module(graph)
    N = graph.num_nodes
    q = module.q(graph.nodes).view(N, 2, 3)
    k = module.k(graph.nodes).view(N, 2, 3)
    v = module.v(graph.nodes).view(N, 2, 4)
    expected = []
    for i in range(N):  # node i attends to the senders of its in-edges
        senders = [int(s) for s, r in zip(graph.senders, graph.receivers) if int(r) == i]
        acc = v.new_zeros(2, 4)
        if senders:
            logits = (q[i] * k[senders]).sum(-1) / (3**0.5 if scale else 1.0)  # [deg, H]
            acc = (torch.softmax(logits, 0).unsqueeze(-1) * v[senders]).sum(0)
        expected.append(acc.reshape(-1))
    expected = torch.stack(expected) if expected else v.new_zeros(0, 8)
    torch.testing.assert_close(out.nodes, expected, rtol=1e-10, atol=1e-12)
    assert out.edges is graph.edges


def test_self_attention_properties_weights_and_gradients():
    seeded()
    graph = corner_case_batch(F64)
    module = ProjectedSelfAttention(heads=3, key_size=2, value_size=2, scale=True)
    check_properties(module, graph)
    N = graph.num_nodes
    keys, queries = module.k(graph.nodes).view(N, 3, 2), module.q(graph.nodes).view(N, 3, 2)
    weights = module.attention.attention_weights(keys, queries, graph)
    in_degree = torch.bincount(graph.receivers, minlength=N)
    totals = gb.aggregate(weights, graph.receivers, N, "sum")
    torch.testing.assert_close(totals, (in_degree > 0).to(F64).unsqueeze(-1).expand(-1, 3), rtol=0, atol=1e-12)
    module(graph).nodes.square().sum().backward()
    assert all(torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0 for p in module.parameters())


@SETTINGS
@given(graphs_tuples(max_graphs=3, max_nodes=5, max_edges=8, node_size=FN, edge_size=None, global_size=None))
def test_self_attention_properties_on_drawn_graphs(graph):
    seeded()
    check_properties(ProjectedSelfAttention(heads=2, key_size=2, value_size=3, scale=False, dtype=torch.float32), graph)


def test_self_attention_two_dimensional_inputs_are_one_head_and_shapes_are_checked():
    seeded()
    graph = corner_case_batch(F64)
    x = torch.randn(9, 4, dtype=F64)
    attention = gb.SelfAttention()
    one_head = x[:, None]
    torch.testing.assert_close(
        attention(x, x, x, graph).nodes, attention(one_head, one_head, one_head, graph).nodes, rtol=0, atol=0
    )
    with pytest.raises(gb.GraphValidationError, match=r"^node_keys: expected shape \[9, num_heads, size\]"):
        attention(x, x[:5], x, graph)
    with pytest.raises(
        gb.GraphValidationError, match=r"^node_queries: expected \[num_heads, size\] \[1, 4\] as node_keys"
    ):
        attention(x, x, x[:, :3], graph)
    with pytest.raises(gb.GraphValidationError, match=r"^node_values: expected 2 heads \(as node_keys\), got 1"):
        attention(x, x.view(9, 2, 2), x.view(9, 2, 2), graph)
    with pytest.raises(TypeError, match=r"^node_values: expected a tensor"):
        attention(None, x, x, graph)


# ----------------------------------------------------------------------------- AttentionReducer


def test_attention_reducer_matches_a_loop_over_segments() -> None:
    torch.manual_seed(3)
    reducer = gb.AttentionReducer(4)
    with torch.no_grad():
        reducer.logit_weight.normal_()
    values = torch.randn(7, 4)
    index = torch.tensor([0, 2, 2, 0, 2, 3, 0])  # segment 1 is empty
    out = reducer(values, index, 4)
    assert out.shape == (4, 4)
    for s in range(4):
        rows = values[index == s]
        if len(rows) == 0:
            torch.testing.assert_close(out[s], torch.zeros(4))
        else:
            w = torch.softmax(rows @ reducer.logit_weight[:, 0], dim=0)
            torch.testing.assert_close(out[s], (w[:, None] * rows).sum(0))


def test_attention_reducer_in_a_graph_network_is_equivariant_and_starts_as_the_mean():
    seeded(4)
    graph = corner_case_batch(F64)
    reducer = gb.AttentionReducer(4).double()
    attention = gb.GraphNetwork(mlp(4), mlp(3), reducer=reducer).double()
    mean = gb.GraphNetwork(attention.edge_block.model, attention.node_block.model, reducer="mean").double()
    torch.testing.assert_close(attention(graph).nodes, mean(graph).nodes)  # zero logits: equal weights
    with torch.no_grad():
        reducer.logit_weight.normal_()
    assert not torch.allclose(attention(graph).nodes, mean(graph).nodes)
    check_properties(attention, graph)
