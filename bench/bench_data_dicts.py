"""Time of ``from_data_dicts`` against ``batch`` on many small graphs.

Setup: ``--graphs`` graphs of 5-15 nodes with about 3 edges per node, node and edge features of
width ``--width`` and globals of width ``--width``, drawn with a fixed seed. Rows:

- ``from_data_dicts (numpy)``: one dict of numpy arrays per graph (the usual data-loader output),
- ``from_data_dicts (torch)``: the same dicts holding tensors,
- ``batch``: ``gb.batch`` of one-graph ``GraphsTuple`` containers built beforehand (not timed),
- ``one-graph containers``: building those containers, the per-graph cost ``batch`` needs first,
- ``hetero from_data_dicts`` / ``hetero batch``: the same graphs as two node types and two edge types.

Medians of ``--repeats`` interleaved repetitions. Usage::

    python bench/bench_data_dicts.py
    python bench/bench_data_dicts.py --graphs 1000 --repeats 9
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Callable

import numpy as np
import torch

import graphblocks as gb
from graphblocks.testing import assert_graphs_equal


def make_dicts(num_graphs: int, width: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    dicts = []
    for _ in range(num_graphs):
        n = int(rng.integers(5, 16))
        e = 3 * n
        dicts.append(
            {
                "nodes": rng.standard_normal((n, width), dtype=np.float32),
                "edges": rng.standard_normal((e, width), dtype=np.float32),
                "senders": rng.integers(0, n, e),
                "receivers": rng.integers(0, n, e),
                "globals": rng.standard_normal(width, dtype=np.float32),
            }
        )
    return dicts


def as_tensors(dicts: list[dict]) -> list[dict]:
    return [{k: torch.as_tensor(v) for k, v in d.items()} for d in dicts]


def as_hetero(dicts: list[dict]) -> list[dict]:
    """Node types ``a`` (the nodes) and ``b`` (the same nodes again); edge types ``a->b`` and ``b->a``."""
    out = []
    for d in dicts:
        ab, ba = ("a", "b"), ("b", "a")
        out.append(
            {
                "nodes": {"a": d["nodes"], "b": d["nodes"]},
                "edges": {ab: d["edges"], ba: d["edges"]},
                "senders": {ab: d["senders"], ba: d["receivers"]},
                "receivers": {ab: d["receivers"], ba: d["senders"]},
                "globals": d["globals"],
            }
        )
    return out


def one_graph(d: dict) -> gb.GraphsTuple:
    return gb.GraphsTuple(
        nodes=torch.as_tensor(d["nodes"]),
        edges=torch.as_tensor(d["edges"]),
        senders=torch.as_tensor(d["senders"]),
        receivers=torch.as_tensor(d["receivers"]),
        globals=torch.as_tensor(d["globals"]).reshape(1, -1),
        n_node=torch.tensor([len(d["nodes"])]),
        n_edge=torch.tensor([len(d["edges"])]),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--graphs", type=int, default=10_000)
    parser.add_argument("--width", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    dicts = make_dicts(args.graphs, args.width, args.seed)
    tensor_dicts = as_tensors(dicts)
    hetero_dicts = as_hetero(dicts)
    graphs = [one_graph(d) for d in dicts]
    hetero_graphs = gb.unbatch(gb.from_data_dicts(hetero_dicts))
    reference = gb.batch(graphs)
    assert_graphs_equal(gb.from_data_dicts(dicts), reference)
    assert_graphs_equal(gb.from_data_dicts(hetero_dicts), gb.batch(hetero_graphs))

    variants: dict[str, Callable[[], object]] = {
        "from_data_dicts (numpy)": lambda: gb.from_data_dicts(dicts),
        "from_data_dicts (torch)": lambda: gb.from_data_dicts(tensor_dicts),
        "batch": lambda: gb.batch(graphs),
        "one-graph containers": lambda: [one_graph(d) for d in dicts],
        "hetero from_data_dicts": lambda: gb.from_data_dicts(hetero_dicts),
        "hetero batch": lambda: gb.batch(hetero_graphs),
    }
    times: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(args.repeats):
        for name, fn in variants.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    print(
        f"{args.graphs} graphs, {reference.num_nodes} nodes, {reference.num_edges} edges, width {args.width}, "
        f"{args.threads} thread(s), median of {args.repeats}"
    )
    base = statistics.median(times["batch"])
    for name, ts in times.items():
        median = statistics.median(ts)
        print(f"  {name:26s} {1e3 * median:9.1f} ms   {median / base:5.2f} x batch")


if __name__ == "__main__":
    main()
