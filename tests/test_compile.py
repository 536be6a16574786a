"""torch.compile, torch.export, pytrees and the tensor-like methods of both containers."""

from __future__ import annotations

import copy
import pickle

import pytest
import torch
import torch.utils._pytree as pytree

import graphblocks as gb
from graphblocks.testing import assert_graphs_close, assert_graphs_equal, corner_case_batch, hetero_corner_case_batch

L = 8


def homogeneous_stack(graph: gb.GraphsTuple) -> gb.Stack:
    fn, fe, fg = graph.nodes.shape[1], graph.edges.shape[1], graph.globals.shape[1]

    def hop() -> gb.GraphNetwork:
        return gb.GraphNetwork(
            gb.MLP([L], fe, in_size=fe + 2 * fn + fg),
            gb.MLP([L], fn, in_size=fn + fe + fg),
            gb.MLP([L], fg, in_size=fn + fe + fg),
            reducer="mean",
            use_globals=True,
        )

    torch.manual_seed(0)
    return gb.Stack.from_factory(hop, num_hops=2)


def hetero_stack(graph: gb.HeteroGraphsTuple) -> gb.Stack:
    width = {t: graph.nodes[t].shape[1] for t in graph.node_types}
    fe = {et: graph.edges[et].shape[1] for et in graph.edge_types}

    def hop() -> gb.HeteroGraphNetwork:
        received = {t: sum(fe[et] for et in graph.edge_types if et.dst == t) for t in graph.node_types}
        return gb.HeteroGraphNetwork(
            {et: gb.MLP([L], fe[et], in_size=fe[et] + width[et.dst] + width[et.src]) for et in graph.edge_types},
            {t: gb.MLP([L], width[t], in_size=width[t] + received[t]) for t in graph.node_types},
            reducer="max",
            type_combine="concat",
        )

    torch.manual_seed(0)
    return gb.Stack.from_factory(hop, num_hops=2)


def padded(graph):
    if isinstance(graph, gb.GraphsTuple):
        return gb.pad(graph, graph.num_nodes + 3, graph.num_edges + 5, graph.num_graphs + 2).graph
    nodes = {t: n + 2 for t, n in graph.num_nodes.items()}
    edges = {et: n + 3 for et, n in graph.num_edges.items()}
    return gb.pad(graph, nodes, edges).graph


# ----------------------------------------------------------------------------- torch.compile


@pytest.mark.parametrize(
    "make_graph, make_stack", [(corner_case_batch, homogeneous_stack), (hetero_corner_case_batch, hetero_stack)]
)
def test_compiled_stack_equals_eager_without_graph_breaks(make_graph, make_stack):
    # Regression: dynamo failed inside the attrs-generated __init__ of the containers.
    graph = padded(make_graph())
    stack = make_stack(graph)
    expected = stack(graph)
    torch._dynamo.reset()
    compiled = torch.compile(stack, backend="eager", fullgraph=True)  # fullgraph: a graph break is an error
    assert_graphs_close(compiled(graph), expected, atol=0, rtol=0)


@pytest.mark.parametrize("compiled_fast_paths", [False, True])
@pytest.mark.parametrize("by_receiver", [True, False])
def test_compiled_forward_nodes_equals_eager_without_graph_breaks(by_receiver, compiled_fast_paths):
    # Fully connected graphs (a block layout; sorted by receiver also a regular one): with the compiled
    # fast paths on, Stack.forward_nodes applies the last edge layer after the aggregation, with the
    # layouts an eager call cached; by default compiled code takes the generic path (eager's generic path).
    torch.manual_seed(0)
    empty = torch.zeros(0, dtype=torch.int64)
    nodes = gb.GraphsTuple(
        torch.randn(12, 3),
        None,
        empty,
        empty,
        torch.randn(3, 2),
        torch.full((3,), 4),
        torch.zeros(3, dtype=torch.int64),
    )
    graph = gb.fully_connect(nodes)
    if by_receiver:
        graph = graph.replace(senders=graph.receivers, receivers=graph.senders)  # sorted by receiver now
    graph = graph.replace(edges=torch.randn(graph.num_edges, 2))
    stack = homogeneous_stack(graph)
    fast = stack.forward_nodes(graph)
    with gb.fast_paths(False):
        generic = stack.forward_nodes(graph)
    torch._dynamo.reset()
    with gb.fast_paths(True, compiled=compiled_fast_paths):
        compiled = torch.compile(stack.forward_nodes, backend="eager", fullgraph=True)
        got = compiled(graph)
    torch.testing.assert_close(got, fast if compiled_fast_paths else generic, atol=0, rtol=0)
    torch.testing.assert_close(fast, stack(graph).nodes)


def test_compiled_stack_on_unpadded_graphs_equals_eager():
    graph = corner_case_batch()
    stack = homogeneous_stack(graph)
    torch._dynamo.reset()
    compiled = torch.compile(stack, backend="eager")
    assert_graphs_close(compiled(graph), stack(graph), atol=0, rtol=0)


def test_inductor_compiled_stack_equals_eager_and_trains():
    graph = padded(corner_case_batch())
    stack = homogeneous_stack(graph)
    torch._dynamo.reset()
    compiled = torch.compile(stack, backend="inductor", fullgraph=True)
    out = compiled(graph)
    assert_graphs_close(out, stack(graph), atol=1e-5, rtol=1e-4)
    out.nodes.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in stack.parameters())


def test_containers_are_built_without_host_syncs_inside_a_compiled_function():
    graph = corner_case_batch()

    def rebuild(g: gb.GraphsTuple) -> gb.GraphsTuple:
        # A new container (new structure, so no carried sizes): sizes come from the shapes.
        return gb.GraphsTuple(
            nodes=g.nodes * 2,
            edges=g.edges,
            senders=g.receivers,
            receivers=g.senders,
            globals=g.globals,
            n_node=g.n_node,
            n_edge=g.n_edge,
        )

    torch._dynamo.reset()
    out = torch.compile(rebuild, backend="eager", fullgraph=True)(graph)
    assert_graphs_equal(out, rebuild(graph))
    assert (out.num_nodes, out.num_edges) == (graph.num_nodes, graph.num_edges)


# ----------------------------------------------------------------------------- torch.export and pytrees


@pytest.mark.parametrize(
    "make_graph, make_stack", [(corner_case_batch, homogeneous_stack), (hetero_corner_case_batch, hetero_stack)]
)
def test_exported_padded_stack_equals_eager(make_graph, make_stack):
    # Regression: export failed on the host sync int(n_node.sum()) at construction.
    graph = padded(make_graph())
    stack = make_stack(graph)
    program = torch.export.export(stack, (graph,))
    out = program.module()(graph)
    assert type(out) is type(graph)
    assert_graphs_close(out, stack(graph), atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("make_graph", [corner_case_batch, hetero_corner_case_batch])
def test_pytree_round_trip_and_tree_map(make_graph):
    graph = make_graph()
    leaves, spec = pytree.tree_flatten(graph)
    assert all(isinstance(leaf, torch.Tensor) for leaf in leaves)
    assert_graphs_equal(pytree.tree_unflatten(leaves, spec), graph)
    doubled = pytree.tree_map(lambda t: t.double() if t.is_floating_point() else t, graph)
    assert type(doubled) is type(graph)
    assert all(leaf.dtype in (torch.float64, torch.int64) for leaf in pytree.tree_leaves(doubled))
    paths = [pytree.keystr(path) for path, _ in pytree.tree_flatten_with_path(graph)[0]]
    assert any("senders" in p for p in paths) and len(paths) == len(leaves)


def test_pytree_of_a_graph_without_node_features_keeps_its_node_count():
    graph = corner_case_batch().replace(nodes=None)
    leaves, spec = pytree.tree_flatten(graph)
    rebuilt = pytree.tree_unflatten(leaves, spec)
    assert rebuilt.num_nodes == graph.num_nodes and rebuilt.nodes is None


def test_tree_map_that_breaks_the_shapes_is_caught():
    graph = corner_case_batch()
    with pytest.raises(gb.GraphValidationError, match="nodes: expected 9 rows"):
        pytree.tree_map(lambda t: t[:2] if t.dim() == 2 and t.shape[0] == 9 else t, graph)


# ----------------------------------------------------------------------------- tensor-like methods


def many_edges_graph() -> gb.GraphsTuple:
    n, e = 3000, 5000
    generator = torch.Generator().manual_seed(0)
    return gb.GraphsTuple(
        nodes=torch.randn(n, 2, generator=generator),
        edges=torch.randn(e, 1, generator=generator),
        senders=torch.randint(0, n, (e,), generator=generator),
        receivers=torch.randint(0, n, (e,), generator=generator),
        globals=torch.randn(1, 1, generator=generator),
        n_node=torch.tensor([n]),
        n_edge=torch.tensor([e]),
    )


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16, torch.float64])
def test_dtype_cast_touches_only_the_feature_fields(dtype):
    # Regression: .to(float16) cast the index fields too (1,689 of 5,000 senders changed).
    graph = many_edges_graph()
    cast = graph.to(dtype)
    for name in ("senders", "receivers", "n_node", "n_edge"):
        assert getattr(cast, name).dtype == torch.int64 and torch.equal(getattr(cast, name), getattr(graph, name))
    assert cast.nodes.dtype == cast.edges.dtype == cast.globals.dtype == dtype
    hetero = hetero_corner_case_batch().to(dtype=dtype)
    assert all(c.dtype == torch.int64 for c in hetero.senders.values())
    assert all(x.dtype == dtype for x in hetero.nodes.values() if x is not None)


@pytest.mark.parametrize("make_graph", [corner_case_batch, hetero_corner_case_batch])
def test_cast_to_a_non_floating_dtype_is_refused(make_graph):
    with pytest.raises(gb.GraphValidationError, match="to: dtype torch.int32 is not a floating point dtype"):
        make_graph().to(torch.int32)


@pytest.mark.parametrize("make_graph", [corner_case_batch, hetero_corner_case_batch])
def test_device_moves_every_field_and_keeps_the_sizes(make_graph):
    graph = make_graph()
    moved = graph.to("meta")  # a device without data: any host sync would fail
    assert moved.device.type == "meta"
    assert pytree.tree_all(lambda t: t.device.type == "meta", moved)
    assert moved.num_nodes == graph.num_nodes and moved.num_edges == graph.num_edges
    back = graph.to(torch.device("cpu"), torch.float64, non_blocking=True)
    assert back.device.type == "cpu" and all(t.dtype in (torch.float64, torch.int64) for t in pytree.tree_leaves(back))
    assert_graphs_equal(graph.cpu(), graph)


@pytest.mark.parametrize("make_graph", [corner_case_batch, hetero_corner_case_batch])
def test_detach_and_clone(make_graph):
    graph = make_graph().map(lambda t: t.clone().requires_grad_(True))
    detached = graph.detach()
    assert not any(t.requires_grad for t in pytree.tree_leaves(detached))
    cloned = graph.clone()
    assert_graphs_equal(cloned.detach(), detached)
    assert all(
        a.data_ptr() != b.data_ptr() for a, b in zip(pytree.tree_leaves(cloned), pytree.tree_leaves(graph)) if a.numel()
    )


@pytest.mark.parametrize("make_graph", [corner_case_batch, hetero_corner_case_batch])
def test_containers_are_immutable_picklable_and_copyable(make_graph):
    graph = make_graph()
    with pytest.raises(AttributeError, match="immutable"):
        graph.nodes = None
    assert_graphs_equal(pickle.loads(pickle.dumps(graph)), graph)
    assert_graphs_equal(copy.deepcopy(graph), graph)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("make_graph", [corner_case_batch, hetero_corner_case_batch])
def test_cuda_and_pinned_memory_round_trip(make_graph):
    graph = make_graph()
    pinned = graph.pin_memory()
    assert pytree.tree_all(lambda t: t.is_pinned(), pinned)
    on_gpu = pinned.cuda(non_blocking=True)
    assert on_gpu.device.type == "cuda"
    assert_graphs_equal(on_gpu.cpu(), graph)


def test_data_loader_recipe_with_batch_as_collate_fn():
    graphs = gb.unbatch(corner_case_batch())
    loader = torch.utils.data.DataLoader(graphs * 3, batch_size=4, shuffle=False, collate_fn=gb.batch)
    batches = list(loader)
    assert [b.num_graphs for b in batches] == [4, 4, 4]
    assert_graphs_equal(batches[0], corner_case_batch())


def test_compiled_attention_equals_eager_without_graph_breaks():
    graph = padded(corner_case_batch())
    torch.manual_seed(0)
    stack = gb.Stack(
        [gb.GAT(4, num_heads=2, in_size=graph.nodes.shape[1]), gb.GAT(3, num_heads=2, in_size=8)], residual=False
    )
    expected = stack(graph)
    torch._dynamo.reset()
    assert_graphs_close(torch.compile(stack, backend="eager", fullgraph=True)(graph), expected, atol=0, rtol=0)
