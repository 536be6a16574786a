"""Smoke tests of the bench/ scripts at tiny sizes (--quick): bench_graphblocks.py runs every workload end to
end; bench_vs_benchmarl.py runs our side (BenchMARL's venv is not needed) and stops on a missing venv."""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import pytest
import torch

import graphblocks as gb
import ppo

BENCH_DIR = Path(__file__).resolve().parents[1] / "bench"


def load_bench(name: str = "bench_graphblocks"):
    spec = importlib.util.spec_from_file_location(name, BENCH_DIR / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    "workload, rows",
    [
        ("swarm", ["graphblocks eager, generic", "graphblocks eager, regular fast path", "bare-MLP floor"]),
        ("sparse", ["graphblocks eager, generic", "bare-MLP floor"]),
        ("batching", ["gb.batch"]),
        ("hetero", ["graphblocks eager, generic", "graphblocks eager, fast paths (default)"]),
    ],
)
def test_quick_run_prints_its_table(workload, rows, capsys):
    load_bench().main(["--quick", "--workload", workload])
    out = capsys.readouterr().out
    for row in rows:
        assert f"| {row} |" in out, out
    if workload != "hetero" and importlib.util.find_spec("torch_geometric") is not None:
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


def test_peer_benchmark_times_one_run_of_our_trainer():
    bench = load_bench("bench_vs_benchmarl")
    timers = bench.run_ours("rendezvous", bench.QUICK, iterations=3, seed=1)
    assert len(timers["collection"]) == len(timers["update"]) == 2  # the warm-up iteration is dropped
    assert all(t > 0 for t in timers["collection"] + timers["update"])
    row = bench.Row("ours", "rendezvous", "PPO", "GNN")
    row.add_round(timers, bench.QUICK.agent_steps)
    mean_iteration = (sum(timers["collection"]) + sum(timers["update"])) / 2  # = the median of two
    assert row.rates == [pytest.approx(bench.QUICK.agent_steps / mean_iteration)]
    assert "| ours | rendezvous | PPO | GNN |" in bench.table([row])


@pytest.mark.slow
def test_peer_benchmark_quick_run_of_our_side_prints_its_table(capsys):
    load_bench("bench_vs_benchmarl").main(["--quick", "--systems", "ours", "--ours", "thesis", "--iterations", "2"])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ours |")]
    assert [row.split(" | ")[1] for row in rows] == ["rendezvous", "dispersion"], out
    assert all(float(row.split(" | ")[4].replace(",", "")) > 0 for row in rows), out
    assert "--set ppo.update_epochs=1 --set ppo.num_minibatches=2" in out  # the shape reached the trainer


@pytest.mark.parametrize(
    "python, problem",
    [
        ("/nonexistent/venv/bin/python", "does not exist"),
        (sys.executable, "cannot import benchmarl"),  # the project's env has no benchmarl
    ],
)
def test_peer_benchmark_without_benchmarl_venv_stops_with_one_line(python, problem, capsys):
    if problem == "cannot import benchmarl" and importlib.util.find_spec("benchmarl") is not None:
        pytest.skip("benchmarl is importable here")
    with pytest.raises(SystemExit) as stop:
        load_bench("bench_vs_benchmarl").main(["--quick", "--benchmarl-python", python])
    message = str(stop.value.code)
    assert message.startswith(f"error: --benchmarl-python: {python}") and problem in message, message
    assert "\n" not in message and "pip install" in message
    assert capsys.readouterr().out == ""  # stopped before any run


def test_box_baselines_script_prints_every_policy(capsys):
    """bench/eval_box_baselines.py at a tiny size: one row per cluster count, start and policy."""
    load_bench("eval_box_baselines").main(
        ["--episodes", "2", "--clusters", "2", "--starts", "random", "--max-steps", "5", "--radius", "3.0"]
    )
    lines = capsys.readouterr().out.strip().splitlines()
    assert "clustered_rate" in lines[0]
    assert [line.split()[:3] for line in lines[1:]] == [["2", "random", p] for p in ("still", "random", "herd")]


def test_peer_benchmark_lever_rows_are_valid_configs_after_the_thesis_settings():
    bench = load_bench("bench_vs_benchmarl")
    assert {v.key for v in bench.OURS} == {
        "thesis",
        "share_gnn",
        "linear",
        "linear+share_gnn",
        "linear_edge_mlp",
        "linear_edge_mlp+share_gnn",
    }
    for variant in bench.OURS:
        overrides = bench.ours_overrides(bench.PROOF_OF_CONCEPT, 3, seed=1, extra=variant.overrides)
        assert overrides[len(overrides) - len(variant.overrides) :] == list(variant.overrides)  # the lever wins
        config = ppo.make_config(variant.task, overrides=overrides)
        assert config.policy.message == (variant.key.split("+")[0] if "linear" in variant.key else "mlp")
        assert config.policy.share_gnn == ("share_gnn" in variant.key)


def test_profile_pursuit_prints_each_rule_and_restores_the_evaders(capsys):
    import swarm.evaders
    import swarm.pursuit

    before = (swarm.evaders.polygon_walk, swarm.pursuit.voronoi_directions)
    load_bench("profile_pursuit").main(["--batch", "4", "--agents", "3", "--rounds", "1", "--steps", "1", "--no-vmas"])
    out = capsys.readouterr().out
    for rule in ("sampled cell", "exact cell", "ridge"):
        assert f"{rule}: " in out
    # 4 cells are few: halfplane_polygon, not the walk (swarm.evaders._FEW_ELEMENTS)
    assert "evader: halfplane_polygon" in out and "evader: _grid_centroids" in out
    assert (swarm.evaders.polygon_walk, swarm.pursuit.voronoi_directions) == before


def test_peer_benchmark_cpu_clock_reads_the_process_cpu_time():
    bench = load_bench("bench_vs_benchmarl")
    clock = bench.cpu_clock()
    assert clock.time is clock.perf_counter is clock.monotonic is time.process_time
    assert clock.sleep is time.sleep  # the rest of the time module as it is
    # ours under --clock cpu: the trainer's timers run on that clock, in the child process
    timers = bench.run_ours("rendezvous", bench.QUICK, iterations=2, seed=1, clock="cpu")
    assert len(timers["collection"]) == 1 and timers["collection"][0] > 0 and timers["update"][0] > 0


def test_peer_benchmark_cpu_clock_program_replaces_the_trainers_clock(monkeypatch):
    import runpy

    import ppo.train

    bench = load_bench("bench_vs_benchmarl")
    seen = {}
    monkeypatch.setattr(runpy, "run_module", lambda name, run_name: seen.update(name=name, clock=ppo.train.time))
    monkeypatch.setattr(ppo.train, "time", ppo.train.time)  # restored afterwards
    monkeypatch.setattr(sys, "argv", ["-c", "train", "rendezvous"])
    exec(bench.OURS_WITH_CPU_CLOCK, {})
    assert seen["name"] == "ppo" and seen["clock"].perf_counter is time.process_time
    assert sys.argv == ["ppo", "train", "rendezvous"]


def test_iteration_profile_splits_the_iteration_into_parts_that_add_up():
    bench = load_bench("profile_iteration")
    shape = load_bench("bench_vs_benchmarl").QUICK
    r = bench.profile(["policy.message=linear"], shape, iterations=1)
    assert r["rollout"] > 0 and r["update"] > 0
    assert all(r[p] > 0 for p in bench.ROLLOUT_PARTS + bench.UPDATE_PARTS)  # every part was seen
    assert sum(r[p] for p in bench.ROLLOUT_PARTS + ["rollout rest"]) == pytest.approx(r["rollout"])
    assert sum(r[p] for p in bench.UPDATE_PARTS + ["update rest"]) == pytest.approx(r["update"])
    assert "| GNN, linear messages |" in bench.table({"GNN, linear messages": r})


def test_bench_swarm_prints_every_pursuit_rule_on_the_cpu_clock(capsys):
    bench = load_bench("bench_swarm")
    argv = ["--batch", "4", "--agents", "3", "--cullings", "none", "--no-large", "--no-boxes", "--no-vmas"]
    bench.main([*argv, "--reps", "1", "--steps", "1", "--clock", "cpu"])
    out = capsys.readouterr().out
    assert "cpu seconds per step" in out
    for label in ("exact cell", "grid 32", "ridge"):
        assert f"swarm pursuit {label}" in out
    assert "compiled" not in out  # only with --compile-evader (its first step compiles for about a minute)
    assert bench.clock is time.thread_time
