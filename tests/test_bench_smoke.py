"""Smoke test of bench/bench_graphblocks.py: every workload runs end to end at tiny sizes (--quick)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

import graphblocks as gb

BENCH = Path(__file__).resolve().parents[1] / "bench" / "bench_graphblocks.py"


def load_bench():
    spec = importlib.util.spec_from_file_location("bench_graphblocks", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("workload, rows", [
    ("swarm", ["graphblocks eager, generic", "graphblocks eager, regular fast path", "bare-MLP floor"]),
    ("sparse", ["graphblocks eager, generic", "bare-MLP floor"]),
    ("batching", ["gb.batch"]),
])
def test_quick_run_prints_its_table(workload, rows, capsys):
    load_bench().main(["--quick", "--workload", workload])
    out = capsys.readouterr().out
    for row in rows:
        assert f"| {row} |" in out, out
    if importlib.util.find_spec("torch_geometric") is not None:
        assert "PyG" in out


def test_random_sparse_graphs_are_valid_and_irregular():
    bench = load_bench()
    graph = bench.random_sparse(16, 20, 60, 4, 8, torch.Generator().manual_seed(0)).validate()
    assert int(graph.n_node.min()) >= 20 and int(graph.n_node.max()) <= 60
    assert torch.equal(graph.n_edge, 4 * graph.n_node)
    assert not bool((graph.senders == graph.receivers).any())  # no self-loops
    assert gb.repeat_count(graph.receivers, graph.num_nodes) is None


def test_fully_connected_graphs_are_sorted_by_receiver():
    graph = load_bench().fully_connected(3, 4, 2, torch.Generator().manual_seed(0)).validate()
    assert gb.repeat_count(graph.receivers, graph.num_nodes) == 3
    assert not bool((graph.senders == graph.receivers).any())
