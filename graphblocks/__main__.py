"""``python -m graphblocks``: a small demo that builds a batch, runs a 2-hop GraphNetwork stack and times it."""

from __future__ import annotations

import time

import torch

import graphblocks as gb


def main() -> None:
    torch.manual_seed(0)
    graphs = []
    for n in (5, 1, 0, 8):
        s, r = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
        keep = s != r
        graphs.append(
            gb.GraphsTuple(
                nodes=torch.randn(n, 4),
                edges=torch.randn(int(keep.sum()), 3),
                senders=s[keep],
                receivers=r[keep],
                globals=torch.randn(1, 2),
                n_node=torch.tensor([n]),
                n_edge=torch.tensor([int(keep.sum())]),
            )
        )
    graph = gb.batch(graphs).validate()
    latent = 16
    encoder = gb.GraphIndependent(
        gb.MLP([], latent, in_size=3), gb.MLP([], latent, in_size=4), gb.MLP([], latent, in_size=2)
    )
    hop = lambda: gb.GraphNetwork(  # noqa: E731
        gb.MLP([latent], latent, in_size=4 * latent),
        gb.MLP([latent], latent, in_size=3 * latent),
        gb.MLP([latent], latent, in_size=3 * latent),
        reducer="mean",
        use_globals=True,
    )
    model = torch.nn.Sequential(encoder, gb.Stack.from_factory(hop, num_hops=2, residual=True))
    start = time.perf_counter()
    out = model(graph)
    elapsed = time.perf_counter() - start
    print(f"input : {graph}")
    print(f"output: {out}")
    print(f"one forward pass of a 2-hop residual stack: {elapsed * 1e3:.1f} ms")
    per_graph = [model(g).globals for g in gb.unbatch(graph)]
    same = torch.allclose(torch.cat(per_graph), out.globals, atol=1e-5)
    print(f"batched output equals per-graph outputs: {same}")


if __name__ == "__main__":
    main()
