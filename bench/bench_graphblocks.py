"""Forward+backward time of graphblocks stacks against PyG and the bare-MLP floor; batching time.

Workloads (``--workload``):

- ``swarm`` (default): a residual ``Stack`` of 2 ``GraphNetwork`` hops on fully connected graphs
  (no self-loops, edges sorted by receiver as the swarm observations), at two shapes: 256 graphs of
  20 nodes at latent 64, and 1536 graphs of 10 nodes at latent 16 (one PPO batch of the thesis
  PoC). Each hop: an edge MLP ``[e, v_recv, v_send] -> latent`` and a node MLP
  ``[v, mean of in-edges] -> latent``, one hidden layer of width ``latent``, ReLU. A third shape is
  one PPO minibatch as ``ppo/policy.py`` trains it: 384 graphs of 10 nodes, latent 16, tanh, the
  input features with gradients (they come from the encoder) and the loss on the nodes only.
- ``sparse``: the same hops, 3 of them, on 512 random graphs of 20-60 nodes with 4 edges per node
  (random in-degrees, unsorted edges: no fast path applies), latent 64; also against PyG's
  ``GINEConv`` (3 residual layers with an MLP of the same shape: a lighter layer, no edge update).
- ``batching``: ``gb.batch`` of 10,000 small graphs against PyG's ``Batch.from_data_list``.
- ``hetero``: the pursuit policy's trunk shape: 1024 worlds of 10 agents and one evader, the agents
  fully connected (``agent->agent``, sorted by receiver) and the evader sending to every agent
  (``evader->agent``), 2 residual ``HeteroGraphNetwork`` hops at latent 32 with tanh, the loss on the
  agent nodes; generic path, the default fast paths (``Stack.forward_nodes``: per edge type block
  layouts, ``HeteroGraphNetwork.forward_residual`` and ``forward_nodes``), and the fast paths without
  the hetero fold and nodes-only hop (the code before them, in the same run).

Rows of the message-passing workloads:

- ``graphblocks eager, generic``: scatter/gather aggregation (``gb.fast_paths(False)``).
- ``graphblocks eager, regular fast path``: the default; where every receiver has the same
  in-degree and the edges are sorted by receiver, aggregations are a reshape and receiver gathers
  a broadcast; where all graphs are copies of one structure (block layout), the receiver and
  sender gathers are one one-hot batched matmul (see ``graphblocks/layout.py``).
- ``graphblocks eager, regular fast path without block layout``: the same with the block layout
  hidden from the blocks (the fast paths before it existed), for the before/after in one run.
- ``graphblocks eager, regular fast path without residual fold``: the same with every hop run as
  ``residual_add(hop(graph), graph)`` (before ``GraphNetwork.forward_residual`` folded the edge
  residual into the edge model's last layer) and ``forward_nodes`` without the in-place activation,
  for the before/after in one run (also ``nodes only without residual fold``, PPO shape).
- ``graphblocks eager, scatter backend``: the torch_scatter aggregation backend (where installed).
- ``graphblocks eager, model without forward_parts``: the MLPs wrapped in plain functions, so the
  blocks build the concatenated ``[E, 3F]`` input, as MetaLayer does.
- ``graphblocks eager, nodes only`` (PPO shape): ``Stack.forward_nodes``, the last hop computing only
  its nodes (its edge MLP's last layer after the aggregation, on the node rows), as the policy does.
- ``graphblocks compiled, generic path`` / ``..., fast paths``: ``torch.compile`` (inductor) of the
  stack with ``gb.fast_paths(True, compiled=False / True)``; by default (``compiled="auto"``, see
  :mod:`graphblocks.layout`) compiled code takes the generic path on 1 thread and the fast paths on
  more. ``..., nodes only``: ``Stack.forward_nodes`` compiled with the default (PPO shape); the hetero
  workload's compiled rows are its ``forward_nodes`` with either setting. Compile
  time is excluded from the timing and printed below the table.
- ``PyG MetaLayer`` / ``PyG GINEConv``: torch_geometric with MLPs of identical shapes.
- ``bare-MLP floor``: the same MLPs on random inputs of the same sizes: no gather, no scatter,
  no input gradients.

Timings interleave the variants repetition by repetition and report medians (wall clock), so the
ratios of one run compare like with like on a noisy machine. Before timing, every graphblocks row
is checked against the generic eager path (outputs equal up to float rounding). Usage::

    python bench/bench_graphblocks.py                      # swarm shapes, 1 and 2 threads
    python bench/bench_graphblocks.py --workload sparse
    python bench/bench_graphblocks.py --workload batching
    python bench/bench_graphblocks.py --workload hetero --threads 1 --clock cpu
    python bench/bench_graphblocks.py --threads 1 --reps 9 --no-compile
    python bench/bench_graphblocks.py --shapes ppo         # only the PPO minibatch shape
    python bench/bench_graphblocks.py --clock cpu          # CPU time instead of wall time (loaded machine)
    python bench/bench_graphblocks.py --quick              # tiny sizes, for the smoke test
"""

from __future__ import annotations

import argparse
import contextlib
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Callable, Iterator, NamedTuple, Optional

import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # time this checkout's graphblocks, not an installed one

import graphblocks as gb  # noqa: E402

Variant = Callable[[], torch.Tensor]  # one forward pass, returning the scalar loss to backpropagate


class Shape(NamedTuple):
    """One column group of the message-passing tables."""

    graphs: int
    nodes: int
    latent: int
    activation: str = "relu"
    ppo: bool = False  # as a PPO update: inputs with gradients (the encoder's output), loss on the nodes only

    @property
    def label(self) -> str:
        return f"{self.graphs} x {self.nodes}, latent {self.latent}" + (
            ", PPO (tanh, loss on nodes)" if self.ppo else ""
        )


SWARM_SHAPES = {
    "latent64": Shape(256, 20, 64),
    "latent16": Shape(1536, 10, 16),
    "ppo": Shape(384, 10, 16, "tanh", ppo=True),
}
QUICK_SHAPES = {"latent64": Shape(4, 5, 8), "latent16": Shape(6, 4, 4), "ppo": Shape(3, 4, 4, "tanh", ppo=True)}


# ----------------------------------------------------------------------------- graphs


def fully_connected(num_graphs: int, nodes: int, latent: int, generator: torch.Generator) -> gb.GraphsTuple:
    """Every ``j -> i`` with ``i != j`` in each graph, sorted by receiver then sender."""
    idx = torch.arange(nodes)
    r, s = torch.meshgrid(idx, idx, indexing="ij")
    keep = s != r
    s, r = s[keep], r[keep]
    offsets = (torch.arange(num_graphs) * nodes).repeat_interleave(s.numel())
    n_edge = torch.full((num_graphs,), s.numel(), dtype=torch.int64)
    return gb.GraphsTuple(
        nodes=torch.randn(num_graphs * nodes, latent, generator=generator),
        edges=torch.randn(num_graphs * s.numel(), latent, generator=generator),
        senders=s.repeat(num_graphs) + offsets,
        receivers=r.repeat(num_graphs) + offsets,
        globals=None,
        n_node=torch.full((num_graphs,), nodes, dtype=torch.int64),
        n_edge=n_edge,
    )


def random_sparse(
    num_graphs: int, min_nodes: int, max_nodes: int, edges_per_node: int, latent: int, generator: torch.Generator
) -> gb.GraphsTuple:
    """Graphs of random size with ``edges_per_node * n`` random edges each (no self-loops), unsorted."""
    n_node = torch.randint(min_nodes, max_nodes + 1, (num_graphs,), generator=generator)
    n_edge = n_node * edges_per_node
    edge_graph = torch.repeat_interleave(torch.arange(num_graphs), n_edge)
    size = n_node[edge_graph]
    first = (torch.cumsum(n_node, 0) - n_node)[edge_graph]
    receivers = (torch.rand(edge_graph.shape, generator=generator) * size).long()
    step = 1 + (torch.rand(edge_graph.shape, generator=generator) * (size - 1)).long()  # never 0: no self-loop
    senders = (receivers + step) % size
    return gb.GraphsTuple(
        nodes=torch.randn(int(n_node.sum()), latent, generator=generator),
        edges=torch.randn(int(n_edge.sum()), latent, generator=generator),
        senders=senders + first,
        receivers=receivers + first,
        globals=None,
        n_node=n_node,
        n_edge=n_edge,
    )


def pursuit_hetero(num_graphs: int, agents: int, latent: int, generator: torch.Generator) -> gb.HeteroGraphsTuple:
    """Per graph ``agents`` agent nodes fully connected (sorted by receiver) and one evader sending to each."""
    idx = torch.arange(agents)
    r, s = torch.meshgrid(idx, idx, indexing="ij")
    keep = s != r
    aa_s, aa_r = s[keep], r[keep]
    graphs = torch.arange(num_graphs)

    def tile(local: torch.Tensor, size: int) -> torch.Tensor:
        return local.repeat(num_graphs) + (graphs * size).repeat_interleave(local.numel())

    aa, ea = gb.EdgeType("agent", "agent"), gb.EdgeType("evader", "agent")
    return gb.HeteroGraphsTuple(
        nodes={
            "agent": torch.randn(num_graphs * agents, latent, generator=generator),
            "evader": torch.randn(num_graphs, latent, generator=generator),
        },
        n_node={"agent": torch.full((num_graphs,), agents), "evader": torch.ones(num_graphs, dtype=torch.int64)},
        edges={
            aa: torch.randn(num_graphs * aa_s.numel(), latent, generator=generator),
            ea: torch.randn(num_graphs * agents, latent, generator=generator),
        },
        senders={aa: tile(aa_s, agents), ea: graphs.repeat_interleave(agents)},
        receivers={aa: tile(aa_r, agents), ea: torch.arange(num_graphs * agents)},
        n_edge={aa: torch.full((num_graphs,), aa_s.numel()), ea: torch.full((num_graphs,), agents)},
    )


# ----------------------------------------------------------------------------- models


def make_mlps(latent: int, hops: int, activation: str = "relu") -> list[tuple[gb.MLP, gb.MLP]]:
    """Per hop: the edge MLP ``3 latent -> latent -> latent`` and the node MLP ``2 latent -> latent -> latent``."""
    return [
        (
            gb.MLP([latent], latent, in_size=3 * latent, activation=activation),
            gb.MLP([latent], latent, in_size=2 * latent, activation=activation),
        )
        for _ in range(hops)
    ]


def graphblocks_stack(mlps, concat_input: bool = False) -> gb.Stack:
    def wrap(m: nn.Module) -> Callable:
        # A plain function hides forward_parts: the block concatenates its inputs.
        return (lambda x: m(x)) if concat_input else m

    return gb.Stack([gb.GraphNetwork(wrap(e), wrap(n), reducer="mean") for e, n in mlps], residual=True)


def pyg_metalayer(mlps) -> Callable:
    from torch_geometric.nn import MetaLayer
    from torch_geometric.utils import scatter

    class EdgeModel(nn.Module):
        def __init__(self, mlp):
            super().__init__()
            self.mlp = mlp

        def forward(self, src, dst, edge_attr, u, batch):
            # graphblocks order: [edge, receiver, sender]; src = x[row] (sender), dst = x[col] (receiver)
            return self.mlp(torch.cat([edge_attr, dst, src], dim=1))

    class NodeModel(nn.Module):
        def __init__(self, mlp):
            super().__init__()
            self.mlp = mlp

        def forward(self, x, edge_index, edge_attr, u, batch):
            agg = scatter(edge_attr, edge_index[1], dim=0, dim_size=x.size(0), reduce="mean")
            return self.mlp(torch.cat([x, agg], dim=1))

    layers = nn.ModuleList(MetaLayer(EdgeModel(e), NodeModel(n)) for e, n in mlps)

    def run(x, edge_index, edge_attr):
        for layer in layers:
            x_new, e_new, _ = layer(x, edge_index, edge_attr)
            x, edge_attr = x + x_new, edge_attr + e_new
        return x, edge_attr

    return run


def pyg_gine(mlps) -> Callable:
    """Residual GINEConv layers ``x + h((1 + eps) x_i + sum_j relu(x_j + e_ji))``, one per MLP ``latent -> latent``."""
    from torch_geometric.nn import GINEConv

    layers = nn.ModuleList(GINEConv(mlp) for mlp in mlps)

    def run(x, edge_index, edge_attr):
        for layer in layers:
            x = x + layer(x, edge_index, edge_attr)
        return x

    return run


# ----------------------------------------------------------------------------- timing


#: ``--clock``: wall time, or the CPU time of the process (all its threads): on a machine shared with
#: other jobs the CPU time leaves out the time the process waits for a core.
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}


def interleaved_medians(
    variants: dict[str, Variant],
    params: list[torch.Tensor],
    reps: int,
    warmup: int,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, float]:
    """Median seconds of forward+backward per variant, the variants taking turns every repetition."""
    times: dict[str, list[float]] = {name: [] for name in variants}
    for rep in range(warmup + reps):
        for name, forward in variants.items():
            for p in params:
                p.grad = None
            start = clock()
            forward().backward()
            if rep >= warmup:
                times[name].append(clock() - start)
    return {name: statistics.median(ts) for name, ts in times.items()}


def graph_loss(
    stack: Callable, graph: gb.GraphsTuple, fast: bool, edges_in_loss: bool = True, compiled_fast: bool = False
) -> Variant:
    """The loss on the stack's output with the fast paths on or off (``compiled_fast``: in compiled code too)."""

    def forward() -> torch.Tensor:
        with gb.fast_paths(fast, compiled=compiled_fast):
            out = stack(graph)
        return out.nodes.sum() + out.edges.sum() if edges_in_loss else out.nodes.sum()

    return forward


def nodes_loss(forward_nodes: Callable, graph: gb.GraphsTuple) -> Variant:
    """The loss on the nodes, from ``Stack.forward_nodes`` (what a PPO policy's heads read)."""

    def forward() -> torch.Tensor:
        return forward_nodes(graph).sum()

    return forward


@contextlib.contextmanager
def no_residual_fold() -> Iterator[None]:
    """Residual hops as ``residual_add(hop(graph), graph)`` and no in-place activation in ``forward_nodes``:
    the code before the fold (a benchmark-only switch: it patches the check and the activation table)."""
    from graphblocks import blocks

    check, inplace = gb.GraphNetwork._residual_fold, blocks._INPLACE_ACTIVATIONS
    gb.GraphNetwork._residual_fold = lambda self, graph: None  # type: ignore[method-assign]
    blocks._INPLACE_ACTIVATIONS = {}
    try:
        yield
    finally:
        gb.GraphNetwork._residual_fold = check  # type: ignore[method-assign]
        blocks._INPLACE_ACTIVATIONS = inplace


@contextlib.contextmanager
def hidden_block_layout() -> Iterator[None]:
    """The blocks see no block layout inside (a benchmark-only switch: it patches the blocks' lookup)."""
    from graphblocks import blocks

    lookup = blocks.graph_block_layout
    blocks.graph_block_layout = lambda graph: None
    try:
        yield
    finally:
        blocks.graph_block_layout = lookup


@contextlib.contextmanager
def no_hetero_fold() -> Iterator[None]:
    """Hetero hops as ``residual_add(hop(graph), graph)`` and ``hop(graph).nodes``, no per-edge-type block
    layouts: the code before them (a benchmark-only switch: it patches the methods and the lookup)."""
    from graphblocks import hetero

    saved = (gb.HeteroGraphNetwork.forward_residual, gb.HeteroGraphNetwork.forward_nodes, hetero.hetero_block_layout)
    gb.HeteroGraphNetwork.forward_residual = lambda self, graph: gb.residual_add(self(graph), graph)  # type: ignore[method-assign]
    gb.HeteroGraphNetwork.forward_nodes = lambda self, graph: self(graph).nodes  # type: ignore[method-assign]
    hetero.hetero_block_layout = lambda graph, edge_type: None
    try:
        yield
    finally:
        gb.HeteroGraphNetwork.forward_residual, gb.HeteroGraphNetwork.forward_nodes = saved[:2]  # type: ignore[method-assign]
        hetero.hetero_block_layout = saved[2]


def hetero_variants(
    graph: gb.HeteroGraphsTuple, latent: int, compile_rows: bool = False, notes: Optional[list[str]] = None
) -> tuple[dict[str, Variant], list[torch.Tensor]]:
    """The hetero workload's rows (see the module docstring) and the parameters to clear between them;
    ``compile_rows``: also ``Stack.forward_nodes`` compiled with the generic path and with the fast paths."""
    torch.manual_seed(0)

    def hop() -> gb.HeteroGraphNetwork:
        return gb.HeteroGraphNetwork(
            {et: gb.MLP([latent], latent, in_size=3 * latent, activation="tanh") for et in graph.edge_types},
            {
                "agent": gb.MLP([latent], latent, in_size=3 * latent, activation="tanh"),
                "evader": gb.MLP([latent], latent, in_size=latent, activation="tanh"),
            },
            reducer="mean",
        )

    stack = gb.Stack([hop(), hop()], residual=True)
    inputs = graph.replace(nodes={t: x.requires_grad_() for t, x in graph.nodes.items()})

    def generic() -> torch.Tensor:
        with gb.fast_paths(False):
            return stack.forward_nodes(inputs)["agent"].sum()

    def fast() -> torch.Tensor:
        return stack.forward_nodes(inputs)["agent"].sum()

    def without_fold() -> torch.Tensor:
        with no_hetero_fold():
            return stack.forward_nodes(inputs)["agent"].sum()

    variants = {
        "graphblocks eager, generic": generic,
        "graphblocks eager, fast paths (default)": fast,
        "graphblocks eager, fast paths without hetero block layout, fold and nodes only": without_fold,
    }
    if compile_rows:
        fast()  # an eager call caches the layouts the compiled fast paths read
        torch._dynamo.reset()
        compiled = torch.compile(stack.forward_nodes, dynamic=False)
        for on in (False, True):

            def run_compiled(on: bool = on) -> torch.Tensor:
                with gb.fast_paths(True, compiled=on):
                    return compiled(inputs)["agent"].sum()

            name = f"graphblocks compiled, {'fast paths' if on else 'generic path'}"
            variants[name] = run_compiled
            if notes is not None:
                notes.append(f"{name}: first forward+backward (compilation) {first_call_seconds(run_compiled):.1f} s")
    for name, forward in variants.items():
        check_same(name, forward, generic)
    gen = torch.Generator().manual_seed(1)
    floor_inputs = []  # every MLP of both hops on random inputs of its input's size: no gather, no scatter
    for block in stack.blocks:
        assert isinstance(block, gb.HeteroGraphNetwork)
        for et in graph.edge_types:
            floor_inputs.append(
                (block.edge_block.models[str(et)], torch.randn(graph.num_edges[et], 3 * latent, generator=gen))
            )
        for t, model in block.node_block.models.items():
            width = model.first.in_features
            floor_inputs.append((model, torch.randn(graph.num_nodes[t], width, generator=gen)))

    def floor() -> torch.Tensor:
        return sum((mlp(x).sum() for mlp, x in floor_inputs), torch.zeros(()))

    variants["bare-MLP floor"] = floor
    return variants, list(stack.parameters()) + list(inputs.nodes.values())


def run_hetero(args) -> None:
    graphs, agents, latent = (3, 4, 4) if args.quick else (1024, 10, 32)
    columns, medians = [], []
    notes: list[str] = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        graph = pursuit_hetero(graphs, agents, latent, torch.Generator().manual_seed(0))
        variants, params = hetero_variants(graph, latent, args.compile, notes)
        columns.append(f"{graphs} worlds x ({agents} agents + 1 evader), latent {latent}, {threads} thr")
        medians.append(interleaved_medians(variants, params, args.reps, args.warmup, CLOCKS[args.clock]))
    print(f"forward+backward, hetero workload, median of {args.reps} interleaved repetitions, {args.clock} clock")
    print_table(columns, medians, "graphblocks eager, generic")
    for note in notes:
        print(f"- {note}")


def first_call_seconds(forward: Variant) -> float:
    """Time of the first forward+backward: for a compiled variant, mostly compilation."""
    start = time.perf_counter()
    forward().backward()
    return time.perf_counter() - start


def check_same(name: str, forward: Variant, reference: Variant) -> None:
    """The loss of ``forward`` equals that of ``reference`` up to float rounding."""
    with torch.no_grad():
        got, want = forward(), reference()
    if not torch.allclose(got, want, rtol=1e-4, atol=1e-3):
        raise AssertionError(f"{name}: loss {got.item()} differs from the generic path's {want.item()}")


def message_passing_variants(
    graph: gb.GraphsTuple, mlps, args, pyg_rows: tuple[str, ...], notes: list[str], ppo: bool = False
) -> tuple[dict[str, Variant], list[torch.Tensor]]:
    """The rows of one shape: graphblocks variants, PyG variants, the floor.

    ``ppo``: the input features get gradients and the loss reads the nodes only (a PPO update).
    """
    latent = graph.nodes.shape[1]
    inputs: list[torch.Tensor] = []
    if ppo:
        inputs = [graph.nodes.detach().requires_grad_(), graph.edges.detach().requires_grad_()]
        graph = graph.replace(nodes=inputs[0], edges=inputs[1])
    with_edges = not ppo
    ours = graphblocks_stack(mlps)
    variants: dict[str, Variant] = {
        "graphblocks eager, generic": graph_loss(ours, graph, False, with_edges),
        "graphblocks eager, regular fast path": graph_loss(ours, graph, True, with_edges),
    }

    def without_block_layout() -> torch.Tensor:
        with hidden_block_layout():
            return graph_loss(ours, graph, True, with_edges)()

    variants["graphblocks eager, regular fast path without block layout"] = without_block_layout

    def without_residual_fold() -> torch.Tensor:
        with no_residual_fold():
            return graph_loss(ours, graph, True, with_edges)()

    variants["graphblocks eager, regular fast path without residual fold"] = without_residual_fold
    if gb.scatter_available():

        def scatter_backend() -> torch.Tensor:
            with gb.aggregation_backend("scatter"):
                return graph_loss(ours, graph, False, with_edges)()

        variants["graphblocks eager, scatter backend"] = scatter_backend
    variants["graphblocks eager, model without forward_parts"] = graph_loss(
        graphblocks_stack(mlps, True), graph, True, with_edges
    )
    if ppo:
        variants["graphblocks eager, nodes only (Stack.forward_nodes)"] = nodes_loss(ours.forward_nodes, graph)

        def nodes_only_without_fold() -> torch.Tensor:
            with no_residual_fold():
                return nodes_loss(ours.forward_nodes, graph)()

        variants["graphblocks eager, nodes only without residual fold"] = nodes_only_without_fold
    if args.compile:
        # An eager call first: it detects and caches the layout, which the compiled code reads
        # (nothing is detected while tracing).
        variants["graphblocks eager, regular fast path"]()
        torch._dynamo.reset()
        compiled = torch.compile(ours, dynamic=False)
        for fast in (False, True):
            name = f"graphblocks compiled, {'fast paths' if fast else 'generic path'}"
            variants[name] = graph_loss(compiled, graph, True, with_edges, compiled_fast=fast)
            notes.append(f"{name}: first forward+backward (compilation) {first_call_seconds(variants[name]):.1f} s")
        if ppo:
            name = "graphblocks compiled, nodes only"
            variants[name] = nodes_loss(torch.compile(ours.forward_nodes, dynamic=False), graph)
            notes.append(f"{name}: first forward+backward (compilation) {first_call_seconds(variants[name]):.1f} s")
    reference = variants["graphblocks eager, generic"]
    for name, forward in variants.items():
        check_same(name, forward, reference)

    params = [p for pair in mlps for m in pair for p in m.parameters()] + inputs
    edge_index = torch.stack([graph.senders, graph.receivers])
    try:
        if "metalayer" in pyg_rows:
            metalayer = pyg_metalayer(mlps)

            def run_metalayer() -> torch.Tensor:
                x, e = metalayer(graph.nodes, edge_index, graph.edges)
                return x.sum() + e.sum() if with_edges else x.sum()

            check_same("PyG MetaLayer", run_metalayer, reference)
            variants["PyG MetaLayer"] = run_metalayer
        if "gine" in pyg_rows:
            gine_mlps = [gb.MLP([latent], latent, in_size=latent) for _ in mlps]
            gine = pyg_gine(gine_mlps)

            def run_gine() -> torch.Tensor:
                return gine(graph.nodes, edge_index, graph.edges).sum()

            variants["PyG GINEConv (lighter: no edge update)"] = run_gine
            params += [p for m in gine_mlps for p in m.parameters()]
    except ImportError:
        notes.append("torch_geometric not installed: no PyG rows (pip install torch-geometric)")

    gen = torch.Generator().manual_seed(1)
    edge_in = torch.randn(graph.num_edges, 3 * latent, generator=gen)
    node_in = torch.randn(graph.num_nodes, 2 * latent, generator=gen)

    def floor() -> torch.Tensor:
        total = edge_in.new_zeros(())
        for e_mlp, n_mlp in mlps:
            total = total + e_mlp(edge_in).sum() + n_mlp(node_in).sum()
        return total

    variants["bare-MLP floor"] = floor
    return variants, params


# ----------------------------------------------------------------------------- tables


def print_table(columns: list[str], medians: list[dict[str, float]], reference: Optional[str]) -> None:
    """One row per variant; per column its ms and ratios to ``reference`` and to the floor."""
    names = list(dict.fromkeys(name for m in medians for name in m))
    header = "| variant |" + "".join(f" {c} | x {reference or '-'} | x floor |" for c in columns)
    print(header)
    print("|---|" + "---|---|---|" * len(columns))
    for name in names:
        cells = []
        for m in medians:
            if name not in m:
                cells.append(" - | - | - |")
                continue
            ref = m.get(reference) if reference else None
            vs_ref = f"{m[name] / ref:.2f}" if ref else "-"
            cells.append(f" {m[name] * 1e3:.1f} ms | {vs_ref} | {m[name] / m['bare-MLP floor']:.2f} |")
        print(f"| {name} |" + "".join(cells))


def run_message_passing(args, shapes: list[Shape], workload: str) -> None:
    columns, medians, notes = [], [], []
    for shape in shapes:
        graphs, nodes, latent = shape.graphs, shape.nodes, shape.latent
        for threads in args.threads:
            torch.set_num_threads(threads)
            gen = torch.Generator().manual_seed(0)
            torch.manual_seed(0)
            if workload == "swarm":
                graph = fully_connected(graphs, nodes, latent, gen)
                mlps = make_mlps(latent, args.hops or 2, shape.activation)
                variants, params = message_passing_variants(graph, mlps, args, ("metalayer",), notes, shape.ppo)
                label = f"{shape.label}, {threads} thr"
            else:
                graph = random_sparse(graphs, nodes, 3 * nodes, 4, latent, gen)
                mlps = make_mlps(latent, args.hops or 3)
                variants, params = message_passing_variants(graph, mlps, args, ("metalayer", "gine"), notes)
                label = f"{graphs} graphs of {nodes}-{3 * nodes} nodes, latent {latent}, {threads} thr"
            columns.append(label)
            notes.append(f"{label}: E = {graph.num_edges}, N = {graph.num_nodes}")
            medians.append(interleaved_medians(variants, params, args.reps, args.warmup, CLOCKS[args.clock]))
    print(f"forward+backward, {workload} workload, median of {args.reps} interleaved repetitions, {args.clock} clock")
    print_table(columns, medians, "PyG MetaLayer")
    for note in notes:
        print(f"- {note}")


def run_batching(args, num_graphs: int) -> None:
    torch.set_num_threads(args.threads[0])
    one = random_sparse(num_graphs, 20, 60, 4, 16, torch.Generator().manual_seed(0))
    ours = gb.unbatch(one)
    variants: dict[str, Callable[[], object]] = {"gb.batch": lambda: gb.batch(ours)}
    try:
        from torch_geometric.data import Batch, Data

        data = [Data(x=g.nodes, edge_index=torch.stack([g.senders, g.receivers]), edge_attr=g.edges) for g in ours]
        variants["PyG Batch.from_data_list"] = lambda: Batch.from_data_list(data)
    except ImportError:
        print("torch_geometric not installed: no Batch.from_data_list row")
    times: dict[str, list[float]] = {name: [] for name in variants}
    for rep in range(args.warmup + args.reps):
        for name, fn in variants.items():
            start = time.perf_counter()
            fn()
            if rep >= args.warmup:
                times[name].append(time.perf_counter() - start)
    med = {name: statistics.median(ts) for name, ts in times.items()}
    ref = med.get("PyG Batch.from_data_list")
    print(
        f"batching {num_graphs} graphs of 20-60 nodes (4 edges per node, 16 features), "
        f"{args.threads[0]} thread(s), median of {args.reps}"
    )
    print("| variant | ms | x from_data_list |\n|---|---|---|")
    for name, t in med.items():
        print(f"| {name} | {t * 1e3:.1f} | {f'{t / ref:.2f}' if ref else '-'} |")


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workload", choices=("swarm", "sparse", "batching", "hetero"), default="swarm")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--hops", type=int, default=None, help="default: 2 (swarm), 3 (sparse)")
    parser.add_argument(
        "--shapes",
        nargs="+",
        choices=tuple(SWARM_SHAPES),
        default=list(SWARM_SHAPES),
        help="swarm workload shapes (default: all)",
    )
    parser.add_argument("--reps", type=int, default=15)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument(
        "--clock",
        choices=tuple(CLOCKS),
        default="wall",
        help="wall time, or the process's CPU time (for a loaded machine; all threads summed)",
    )
    parser.add_argument("--no-compile", dest="compile", action="store_false", help="leave out the compiled rows")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, 2 repetitions, no compile (smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.reps, args.warmup, args.compile, args.threads = 2, 1, False, args.threads[:1]
    print(f"torch {torch.__version__}, python {platform.python_version()}, {sys.platform}")
    if args.workload == "swarm":
        table = QUICK_SHAPES if args.quick else SWARM_SHAPES
        run_message_passing(args, [table[name] for name in args.shapes], "swarm")
    elif args.workload == "sparse":
        run_message_passing(args, [Shape(4, 5, 8)] if args.quick else [Shape(512, 20, 64)], "sparse")
    elif args.workload == "hetero":
        run_hetero(args)
    else:
        run_batching(args, 50 if args.quick else 10_000)


if __name__ == "__main__":
    main()
