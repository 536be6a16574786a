"""Large swarms: whole PPO iterations in one world of N = 10,000 agents against the proof of concept (N = 10).

Shapes (the rendezvous preset: 24 steps, 4 epochs, 2 hops, latent 16, separate actor and critic):

- ``N=10 PoC``: 64 worlds of 10 agents, no culling (the thesis proof of concept);
- ``kNN``: one world of ``--agents`` agents, kNN culling ``k = 8``;
- ``radius``: the same with radius culling ``r = 2`` at the PoC's density (``W = 12 sqrt(N / 10)`` for both),

the large ones with the defaults (``ppo.max_minibatch_agents`` = 16384: the preset's 4 minibatches of 6
graphs of 10,000 agents become 24 minibatches of one graph; ``eval.max_batch_agents`` = 16384: the
evaluation's policy acts on one world at a time) and, with ``--no-limits``, also without these limits
(both 0: the behaviour before them). Timing: every shape's trainer runs one iteration in turn (interleaved,
after one warm-up round), timed by wall clock and by this process's CPU time (which a shared machine
disturbs less); medians, and the ratio of each shape's agent-steps/s to the PoC's.

``--memory``: each shape in a fresh process running a whole short training run (``--iterations``, with its
final evaluation of ``eval.episodes`` worlds, the preset's unless ``--eval-episodes``), which prints its peak
RSS (and the peak CUDA memory on a GPU run).

Usage::

    python -m bench.bench_scale                       # interleaved timing, 4 rounds, 1 thread
    python -m bench.bench_scale --memory              # peak memory of each shape's run
    python -m bench.bench_scale --memory --no-limits   # also the rows without the memory limits
    python -m bench.bench_scale --agents 1000 --rounds 3
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import torch

import ppo
from bench.bench_ppo import timing_overrides

#: The memory limits off: every minibatch of T*B/num_minibatches graphs, every evaluation world at once.
NO_LIMITS = ["ppo.max_minibatch_agents=0", "eval.max_batch_agents=0"]


def shapes(agents: int, no_limits: bool = False) -> dict[str, tuple[int, int, list[str]]]:
    """Shape name -> (agents, worlds, config overrides)."""
    world = f"env.options.world_size={12.0 * math.sqrt(agents / 10)}"
    cullings = {
        "kNN": ['env.options.culling="knn"', "env.options.k=8", world],
        "radius": ['env.options.culling="radius"', "env.options.radius=2.0", world],
    }
    out = {"N=10 PoC": (10, 64, [])}
    for culling, options in cullings.items():
        out[f"N={agents} {culling}"] = (agents, 1, options)
        if no_limits:
            out[f"N={agents} {culling}, no limits"] = (agents, 1, options + NO_LIMITS)
    return out


def timing(table: dict[str, tuple[int, int, list[str]]], rounds: int, threads: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        trainers = {}
        for i, (name, (N, B, extra)) in enumerate(table.items()):
            config = ppo.make_config("rendezvous", overrides=extra + timing_overrides(N, B, rounds + 1, threads))
            trainers[name] = (ppo.Trainer(config, f"{tmp}/{i}", log=lambda _: None), config.ppo.num_steps * B * N)
        rows: dict[str, dict[str, list[float]]] = {n: {"wall": [], "cpu": [], "roll": [], "upd": []} for n in table}
        for iteration in range(1, rounds + 2):
            for name, (trainer, agent_steps) in trainers.items():
                for group in trainer.optimizer.param_groups:
                    group["lr"] = trainer.learning_rate(iteration)
                wall, cpu = time.perf_counter(), time.process_time()
                data = trainer.rollout(iteration)
                cpu_rollout = time.process_time()
                trainer.update(data)
                wall, cpu_end = time.perf_counter() - wall, time.process_time()
                if iteration > 1:  # the first round warms up
                    r = rows[name]
                    r["wall"].append(agent_steps / wall)
                    r["cpu"].append(agent_steps / (cpu_end - cpu))
                    r["roll"].append(cpu_rollout - cpu)
                    r["upd"].append(cpu_end - cpu_rollout)
    base = statistics.median(rows["N=10 PoC"]["cpu"])
    print(f"rendezvous preset, {threads} thread(s), medians of {rounds} interleaved rounds")
    print("| shape | agent-steps/s (CPU time) | x N=10 | rollout CPU s | update CPU s | agent-steps/s (wall) |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        cpu = statistics.median(r["cpu"])
        print(
            f"| {name} | {cpu:,.0f} | {cpu / base:.2f} | {statistics.median(r['roll']):.2f} | "
            f"{statistics.median(r['upd']):.2f} | {statistics.median(r['wall']):,.0f} |"
        )


def one_run(N: int, B: int, extra: list[str], iterations: int, threads: int, eval_episodes: int | None) -> dict:
    """A whole training run of one shape (final evaluation included); its peak memory."""
    overrides = extra + timing_overrides(N, B, iterations, threads)
    if eval_episodes is not None:
        overrides.append(f"eval.episodes={eval_episodes}")
    config = ppo.make_config("rendezvous", overrides=overrides)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as run_dir:
        ppo.Trainer(config, run_dir, log=lambda _: None).run()
    out = {
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "seconds": time.perf_counter() - start,
        "eval_episodes": config.eval.episodes,
    }
    if torch.cuda.is_available():
        out["peak_cuda_mb"] = torch.cuda.max_memory_allocated() / 2**20
    return out


def memory(
    table: dict[str, tuple[int, int, list[str]]], iterations: int, threads: int, eval_episodes: int | None
) -> None:
    print(f"peak memory of whole runs ({iterations} iterations + the final evaluation), one fresh process each")
    print("| shape | eval worlds | peak RSS MB | peak CUDA MB | run s |")
    print("|---|---|---|---|---|")
    for name, (N, B, extra) in table.items():
        job = json.dumps([N, B, extra, iterations, threads, eval_episodes])
        done = subprocess.run(
            [sys.executable, "-m", "bench.bench_scale", "--one", job], capture_output=True, text=True, check=False
        )
        if done.returncode != 0:
            raise SystemExit(f"{name}: the run failed:\n{done.stderr}")
        r = json.loads(done.stdout.strip().splitlines()[-1])
        cuda = f"{r['peak_cuda_mb']:,.0f}" if "peak_cuda_mb" in r else "-"
        print(f"| {name} | {r['eval_episodes']} | {r['peak_rss_mb']:,.0f} | {cuda} | {r['seconds']:.0f} |")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agents", type=int, default=10000, help="N of the one-world shapes (default 10000)")
    p.add_argument("--no-limits", action="store_true", help="also the large shapes without the memory limits")
    p.add_argument("--rounds", type=int, default=4, help="timed rounds after the warm-up round")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--memory", action="store_true", help="peak memory of a whole run per shape instead of timing")
    p.add_argument("--iterations", type=int, default=2, help="iterations of each --memory run")
    p.add_argument("--eval-episodes", type=int, default=None, help="eval.episodes of the --memory runs")
    p.add_argument("--one", default=None, help=argparse.SUPPRESS)  # internal: one --memory run, JSON job
    args = p.parse_args(argv)
    if args.agents < 2 or args.rounds < 1 or args.iterations < 1:
        raise SystemExit("--agents must be >= 2; --rounds and --iterations >= 1")
    torch.set_num_threads(args.threads)
    if args.one is not None:
        print(json.dumps(one_run(*json.loads(args.one))))
        return
    table = shapes(args.agents, args.no_limits)
    if args.memory:
        memory(table, args.iterations, args.threads, args.eval_episodes)
    else:
        timing(table, args.rounds, args.threads)


if __name__ == "__main__":
    main()
