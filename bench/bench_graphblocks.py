"""Forward+backward time of a 2-hop GraphNetwork Stack against PyG MetaLayer and the bare-MLP floor.

Setup (the graphblocks issue): ``--graphs`` fully connected graphs (no self-loops) of
``--nodes`` nodes, latent width ``--latent`` on nodes and edges, ``--hops`` residual hops, each
hop an edge MLP ``[e, v_recv, v_send] -> latent`` and a node MLP ``[v, mean of in-edges] -> latent``,
both with one hidden layer of width ``latent`` and ReLU.

Rows:
- ``graphblocks (torch)`` / ``graphblocks (scatter)``: ``Stack`` of ``GraphNetwork`` with the two
  aggregation backends (the scatter row only where torch_scatter is installed).
- ``graphblocks, concat input``: the same modules wrapped so the blocks see plain callables and
  build the concatenated input (what any non-``MLP`` model gets): isolates the ``forward_parts`` gain.
- ``PyG MetaLayer``: torch_geometric's MetaLayer with MLPs of identical shapes (where installed).
- ``bare-MLP floor``: the same MLPs on random inputs of the same sizes, no gather or scatter.

Timings interleave the variants repetition by repetition and report medians, so the ratios of
one run compare like with like on a noisy machine. Usage::

    python bench/bench_graphblocks.py                       # the issue's setting: 256 x 20, latent 64
    python bench/bench_graphblocks.py --graphs 1536 --nodes 10 --latent 16   # one PPO batch of the thesis PoC
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Callable

import torch
from torch import nn

import graphblocks as gb


def fully_connected(num_graphs: int, nodes: int, latent: int, generator: torch.Generator) -> gb.GraphsTuple:
    idx = torch.arange(nodes)
    s, r = torch.meshgrid(idx, idx, indexing="ij")
    keep = s != r
    s, r = s[keep], r[keep]
    offsets = (torch.arange(num_graphs) * nodes).repeat_interleave(s.numel())
    senders = s.repeat(num_graphs) + offsets
    receivers = r.repeat(num_graphs) + offsets
    n_edge = torch.full((num_graphs,), s.numel(), dtype=torch.int64)
    return gb.GraphsTuple(
        nodes=torch.randn(num_graphs * nodes, latent, generator=generator),
        edges=torch.randn(int(n_edge.sum()), latent, generator=generator),
        senders=senders,
        receivers=receivers,
        globals=None,
        n_node=torch.full((num_graphs,), nodes, dtype=torch.int64),
        n_edge=n_edge,
    )


def make_mlps(latent: int, hops: int) -> list[tuple[gb.MLP, gb.MLP]]:
    return [
        (gb.MLP([latent], latent, in_size=3 * latent), gb.MLP([latent], latent, in_size=2 * latent))
        for _ in range(hops)
    ]


def graphblocks_stack(mlps, concat_input: bool) -> gb.Stack:
    def wrap(m: nn.Module) -> Callable:
        # A plain function hides forward_parts: the block concatenates its inputs.
        return (lambda x: m(x)) if concat_input else m

    hops = [gb.GraphNetwork(wrap(e), wrap(n), reducer="mean") for e, n in mlps]
    return gb.Stack(hops, residual=True)


def pyg_stack(mlps):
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


def timed(fn: Callable[[], torch.Tensor]) -> float:
    start = time.perf_counter()
    loss = fn()
    loss.backward()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--graphs", type=int, default=256)
    parser.add_argument("--nodes", type=int, default=20)
    parser.add_argument("--latent", type=int, default=64)
    parser.add_argument("--hops", type=int, default=2)
    parser.add_argument("--reps", type=int, default=15)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    gen = torch.Generator().manual_seed(0)
    graph = fully_connected(args.graphs, args.nodes, args.latent, gen)
    mlps = make_mlps(args.latent, args.hops)
    E, N = graph.num_edges, graph.num_nodes

    variants: dict[str, Callable[[], torch.Tensor]] = {}
    ours = graphblocks_stack(mlps, concat_input=False)
    ours_concat = graphblocks_stack(mlps, concat_input=True)

    def run_ours(stack, backend):
        def f():
            with gb.aggregation_backend(backend):
                out = stack(graph)
            return out.nodes.sum() + out.edges.sum()
        return f

    variants["graphblocks (torch)"] = run_ours(ours, "torch")
    if gb.scatter_available():
        variants["graphblocks (scatter)"] = run_ours(ours, "scatter")
    variants["graphblocks, concat input"] = run_ours(ours_concat, "torch")
    try:
        pyg = pyg_stack(mlps)
        edge_index = torch.stack([graph.senders, graph.receivers])

        def run_pyg():
            x, e = pyg(graph.nodes, edge_index, graph.edges)
            return x.sum() + e.sum()

        variants["PyG MetaLayer"] = run_pyg
    except ImportError:
        print("torch_geometric not installed: no MetaLayer row (pip install torch-geometric)")

    edge_in = torch.randn(E, 3 * args.latent, generator=gen)
    node_in = torch.randn(N, 2 * args.latent, generator=gen)

    def run_floor():
        total = 0.0
        for e_mlp, n_mlp in mlps:
            total = total + e_mlp(edge_in).sum() + n_mlp(node_in).sum()
        return total

    variants["bare-MLP floor"] = run_floor

    params = [p for pair in mlps for m in pair for p in m.parameters()]
    times: dict[str, list[float]] = {k: [] for k in variants}
    for rep in range(args.warmup + args.reps):
        for name, fn in variants.items():
            for p in params:
                p.grad = None
            t = timed(fn)
            if rep >= args.warmup:
                times[name].append(t)

    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"fwd+bwd, {args.hops} hops, {args.graphs} graphs x {args.nodes} nodes (E={E}, N={N}), latent {args.latent}, "
          f"{args.threads} threads, median of {args.reps}")
    ref_pyg = med.get("PyG MetaLayer")
    ref_floor = med["bare-MLP floor"]
    print(f"| {'variant':<28} | {'ms':>8} | {'x MetaLayer':>11} | {'x floor':>8} |")
    print(f"|{'-' * 30}|{'-' * 10}|{'-' * 13}|{'-' * 10}|")
    for name, t in med.items():
        vs_pyg = f"{t / ref_pyg:.2f}" if ref_pyg else "-"
        print(f"| {name:<28} | {t * 1e3:8.1f} | {vs_pyg:>11} | {t / ref_floor:8.2f} |")


if __name__ == "__main__":
    main()
