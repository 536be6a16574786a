"""The cost of a PPO iteration lever by lever, and what the levers that change learning cost in time-to-solve.

Each row is a *lever*: config overrides on top of the rendezvous preset (the thesis' proof of concept:
10 agents, torus of side 12, 24-step episodes, no culling, 2 hops, latent 16). ``thesis`` is the
thesis reproduction's settings (``experiments/configs/rendezvous-thesis.toml``: separate actor and
critic GNNs, 64 worlds, 4 epochs x 4 minibatches), the other lever rows change one thing of it, and
``preset`` is the preset as it is (``python -m ppo train rendezvous``). Every measurement runs in a fresh
process (so peak memory and compile caches belong to one row), and the rows take turns round by
round, so the ratios of one run compare like with like on a busy machine.

Speed table (default): ``--iterations`` iterations of each row (rollout and update as in
``Trainer.run``, no evaluations or checkpoints); per round the median over the iterations after the
first (the warm-up, which also compiles), then the median over ``--rounds`` rounds of:

- rollout s: stepping the env, normalizing observations, sampling actions, values;
- update s: GAE and the ``update_epochs x num_minibatches`` PPO minibatch steps;
- bare s: the floor of the update: forward + backward + Adam step of the same networks on as many
  minibatches of the same size from the same rollout, with a plain loss (no PPO loss, statistics,
  checks or minibatch gathering: those are selected before the clock starts);
- update / bare: the update's overhead over the networks it trains;
- iteration agent-steps/s = num_steps * worlds * N / (rollout + update), and its ratio to ``thesis``;
- peak RSS of the process (``resource.getrusage``; on CUDA also ``torch.cuda.max_memory_allocated``);
- 1st iteration extra s: the warm-up's surplus over a later iteration (compiling, with ``compile``).

Solve table (``--solve``): each row trains the proof of concept from scratch for every ``--seeds``
seed, evaluating every ``--eval-every`` iterations (default 1, for every row alike: evaluations are not
training time), with two criteria of "solved" (final mean pairwise distance <= 0.02 W):

- circle: the deterministic circle-start trajectory is solved (one trajectory; issue 10's target);
- random: at least ``--random-threshold`` (0.9) of the evaluation protocol's 64 fixed random starts
  are solved (the preset's early stop); every row stops there (or at ``train.num_iterations``).

It prints per seed the iteration and the training time (rollout + update, the ``time`` column of
metrics.csv) of the first evaluation that met each criterion, the medians over the seeds (an unsolved
run counts as slower than any solved one), and the wall and CPU time of the whole run (evaluations
included; with one thread the CPU time is close to what the run takes on a quiet machine).

Usage::

    python -m bench.bench_ppo                                   # speed table, N = 10, every lever, 3 rounds
    python -m bench.bench_ppo --rows thesis share_gnn preset --agents 10 20 --rounds 5
    python -m bench.bench_ppo --solve --rows thesis preset --seeds 1 2 3 --threads 2  # time-to-solve
    python -m bench.bench_ppo --rows preset --agents 1000 --envs 1 --set 'env.options.culling="knn"' \\
        --set env.options.k=8
"""

from __future__ import annotations

import argparse
import concurrent.futures
import copy
import multiprocessing
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Optional

import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import ppo  # noqa: E402
import swarm  # noqa: E402
from ppo.algorithm import GraphStore  # noqa: E402

THESIS = str(ROOT / "experiments" / "configs" / "rendezvous-thesis.toml")
SOLVED_METRIC = "final_mean_pairwise_distance"
#: the proof of concept's "solved": final mean pairwise distance <= 0.02 W
SOLVED_DISTANCE = swarm.RendezvousEnv.solved_distance

#: lever name -> (config file or None for the preset alone, overrides)
ROWS: dict[str, tuple[Optional[str], list[str]]] = {
    "thesis": (THESIS, []),
    "share_gnn": (THESIS, ["policy.share_gnn=true"]),
    "compile": (THESIS, ["policy.compile=true"]),
    "share_gnn + compile": (THESIS, ["policy.share_gnn=true", "policy.compile=true"]),
    "epochs 2 x minibatches 4": (THESIS, ["ppo.update_epochs=2"]),
    "epochs 4 x minibatches 2": (THESIS, ["ppo.num_minibatches=2"]),
    "epochs 2 x minibatches 2": (THESIS, ["ppo.update_epochs=2", "ppo.num_minibatches=2"]),
    "epochs 4 x minibatches 8": (THESIS, ["ppo.num_minibatches=8"]),
    "32 worlds": (THESIS, ["env.num_envs=32"]),
    "normalize_value": (THESIS, ["ppo.normalize_value=true"]),
    "linear messages": (THESIS, ["policy.message=linear"]),
    "share_gnn + linear messages": (THESIS, ["policy.share_gnn=true", "policy.message=linear"]),
    "linear messages, edge MLP": (THESIS, ["policy.message=linear_edge_mlp"]),
    "share_gnn + linear messages, edge MLP": (THESIS, ["policy.share_gnn=true", "policy.message=linear_edge_mlp"]),
    "preset": (None, []),
    "preset + linear messages": (None, ["policy.message=linear"]),
    "preset + linear messages, edge MLP": (None, ["policy.message=linear_edge_mlp"]),
}
#: the solve table's default rows (a run to solved takes 10-100 iterations)
SOLVE_ROWS = ["thesis", "share_gnn", "normalize_value", "preset"]
QUIET = ["train.plots=false", "train.tensorboard=false", "train.progress=false"]


def make_row_config(row: str, extra: list[str]) -> ppo.Config:
    path, overrides = ROWS[row]
    return ppo.make_config("rendezvous", path, overrides=overrides + extra + QUIET)


def timing_overrides(num_agents: int, num_envs: int, iterations: int, threads: int) -> list[str]:
    """Config overrides of a timing run: this swarm size and world count, nothing written or shown during
    training (no periodic evaluation, plots, TensorBoard, progress bar; one checkpoint at the end)."""
    return [
        f"env.num_agents={num_agents}",
        f"env.num_envs={num_envs}",
        f"train.num_iterations={iterations}",
        "train.eval_every=0",
        f"train.checkpoint_every={iterations}",
        f"train.num_threads={threads}",
        *QUIET,
    ]


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def peak_memory_mb(device: torch.device) -> dict[str, float]:
    """Peak RSS of this process (and peak CUDA memory allocated on ``device``), in MiB."""
    scale = 1024.0 if sys.platform != "darwin" else 1024.0 * 1024.0  # ru_maxrss: KiB on Linux, bytes on macOS
    out = {"peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / scale}
    if device.type == "cuda":
        out["peak_cuda_mb"] = torch.cuda.max_memory_allocated(device) / 2**20
    return out


def time_bare_update(trainer: ppo.Trainer, data: dict[str, Any]) -> float:
    """Seconds of forward + backward + Adam step of the trainer's networks on ``update_epochs x
    num_minibatches`` minibatches of the update's size from ``data``, with a plain loss; the policy and
    the optimizer are restored afterwards, so the run continues as if it had not happened."""
    c = trainer.config.ppo
    policy, optimizer, device = trainer.policy, trainer.optimizer, trainer.device
    store = GraphStore(data["graphs"])
    size = max(1, store.num_graphs // c.num_minibatches)
    generator = torch.Generator(device=device).manual_seed(0)
    minibatches = [
        store.select(torch.randperm(store.num_graphs, generator=generator, device=device)[:size])
        for _ in range(c.update_epochs * c.num_minibatches)
    ]
    saved = copy.deepcopy((policy.state_dict(), optimizer.state_dict()))
    _sync(device)
    start = time.perf_counter()
    for graph in minibatches:
        mean, value = policy.mean_and_value(graph)
        loss = mean.square().mean() + value.square().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    _sync(device)
    seconds = time.perf_counter() - start
    policy.load_state_dict(saved[0])
    optimizer.load_state_dict(saved[1])
    return seconds


def measure_speed(
    row: str, extra: list[str], num_agents: int, num_envs: Optional[int], iterations: int, threads: int
) -> dict[str, float]:
    """One row of the speed table: per-iteration medians (after the first iteration) of one training run
    of ``num_agents`` agents in ``num_envs`` worlds (default: the row's ``env.num_envs``)."""
    torch.set_num_threads(threads)
    num_envs = num_envs or make_row_config(row, extra).env.num_envs
    config = make_row_config(row, extra + timing_overrides(num_agents, num_envs, iterations, threads))
    times: dict[str, list[float]] = {"rollout_s": [], "update_s": [], "bare_s": []}
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = ppo.Trainer(config, run_dir, log=lambda _: None)
        device = trainer.device
        for iteration in range(1, iterations + 1):  # Trainer.run without evaluations and checkpoints
            for group in trainer.optimizer.param_groups:
                group["lr"] = trainer.learning_rate(iteration)
            _sync(device)
            start = time.perf_counter()
            data = trainer.rollout(iteration)
            _sync(device)
            rolled = time.perf_counter()
            trainer.update(data)
            _sync(device)
            times["rollout_s"].append(rolled - start)
            times["update_s"].append(time.perf_counter() - rolled)
            times["bare_s"].append(time_bare_update(trainer, data))
        agent_steps = config.ppo.num_steps * trainer.num_envs * trainer.num_agents
    first = times["rollout_s"][0] + times["update_s"][0]
    result = {k: statistics.median(v[1:] or v) for k, v in times.items()}
    result["agent_steps"] = agent_steps
    result["warmup_extra_s"] = first - (result["rollout_s"] + result["update_s"])
    result.update(peak_memory_mb(device))
    return result


#: the random-start criterion's metric: the solved rate over the evaluation protocol's random starts
RANDOM_SOLVED_METRIC = "random_solved_rate"


def first_solved(
    rows: list[dict[str, Any]], threshold: float, metric: str = SOLVED_METRIC, below: bool = True
) -> Optional[dict[str, Any]]:
    """The first metrics row whose evaluation met ``eval_<metric> <= threshold`` (``>=`` if not ``below``)."""
    for row in rows:
        value = row.get(f"eval_{metric}")
        if value is not None and (value <= threshold if below else value >= threshold):
            return row
    return None


def measure_solve(row: str, extra: list[str], seed: int, threads: int, random_threshold: float) -> dict[str, Any]:
    """One cell of the solve table: a training run from scratch that stops when the random starts are solved.

    Every row gets the same stop (``random_solved_rate >= random_threshold``), whatever its own config says,
    so that the rows compare like with like; the circle-start criterion is read from the same evaluations.
    """
    torch.set_num_threads(threads)
    config = make_row_config(row, extra + [f"train.seed={seed}", f"train.num_threads={threads}"])
    config.train.stop_metric = RANDOM_SOLVED_METRIC
    config.train.stop_below = False
    config.train.stop_threshold = random_threshold
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = ppo.Trainer(config, run_dir, log=lambda _: None)
        start, start_cpu = time.perf_counter(), time.process_time()
        trainer.run()
        wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    evaluated = [r for r in trainer.rows if f"eval_{RANDOM_SOLVED_METRIC}" in r]
    result: dict[str, Any] = {
        "seed": seed,
        "wall_s": wall,
        "cpu_s": cpu,
        "iterations": trainer.iteration,
        "final_distance": evaluated[-1][f"eval_{SOLVED_METRIC}"] if evaluated else float("nan"),
        "final_random_rate": evaluated[-1][f"eval_{RANDOM_SOLVED_METRIC}"] if evaluated else float("nan"),
    }
    criteria = {
        "circle": (SOLVED_METRIC, SOLVED_DISTANCE, True),
        "random": (RANDOM_SOLVED_METRIC, random_threshold, False),
    }
    for name, (metric, threshold, below) in criteria.items():
        solved = first_solved(trainer.rows, threshold, metric, below)
        if solved is not None:
            result[name] = {"iteration": solved["iteration"], "s": solved["time"], "agent_steps": solved["agent_steps"]}
    result.update(peak_memory_mb(trainer.device))
    return result


def run_isolated(fn: Callable[..., Any], *args: Any, in_process: bool = False) -> Any:
    """``fn(*args)`` in a fresh spawned process (its own peak RSS and compile caches), or here."""
    if in_process:
        return fn(*args)
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
        return pool.submit(fn, *args).result()


def _fmt(x: Optional[float], spec: str) -> str:
    return "-" if x is None else format(x, spec)


def speed_table(rows: list[str], results: dict[str, list[dict[str, float]]], baseline: Optional[str]) -> list[str]:
    """Markdown lines of the speed table: medians over rounds of each row's measurements."""
    cuda = any("peak_cuda_mb" in r for rs in results.values() for r in rs)
    head = (
        [
            "lever",
            "rollout s",
            "update s",
            "bare s",
            "update / bare",
            "iteration agent-steps/s",
            f"x {baseline}" if baseline else "x first",
            "peak RSS MB",
        ]
        + (["peak CUDA MB"] if cuda else [])
        + ["1st iteration extra s"]
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    medians = {row: {k: statistics.median(r[k] for r in results[row]) for k in results[row][0]} for row in rows}
    reference = medians[baseline if baseline in medians else rows[0]]
    base_rate = reference["agent_steps"] / (reference["rollout_s"] + reference["update_s"])
    for row in rows:
        m = medians[row]
        rate = m["agent_steps"] / (m["rollout_s"] + m["update_s"])
        cells = (
            [
                row,
                f"{m['rollout_s']:.3f}",
                f"{m['update_s']:.3f}",
                f"{m['bare_s']:.3f}",
                f"{m['update_s'] / m['bare_s']:.2f}",
                f"{rate:,.0f}",
                f"{rate / base_rate:.2f}",
                f"{m['peak_rss_mb']:,.0f}",
            ]
            + ([_fmt(m.get("peak_cuda_mb"), ",.0f")] if cuda else [])
            + [f"{m['warmup_extra_s']:.1f}"]
        )
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _median_time(results: list[dict[str, Any]], criterion: str) -> Optional[float]:
    """Median training time to ``criterion`` over the seeds; unsolved runs count as infinitely slow."""
    times = sorted(r[criterion]["s"] for r in results if criterion in r)
    median = statistics.median(times + [float("inf")] * (len(results) - len(times)))
    return None if median == float("inf") else median


def solve_table(rows: list[str], results: dict[str, list[dict[str, Any]]], random_threshold: float) -> list[str]:
    """Markdown lines of the solve table: per seed ``iteration / training s`` of the first solve, both criteria."""
    seeds = [r["seed"] for r in results[rows[0]]]
    head = (
        ["lever"]
        + [f"seed {s}: circle / random, iteration (s)" for s in seeds]
        + ["median s to circle", "median s to random", "random solved", "median wall s per run"]
        + ["median CPU s per run", "peak RSS MB"]
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for row in rows:
        cells = [row]
        for r in results[row]:
            parts = [f"{r[c]['iteration']} ({r[c]['s']:.1f})" if c in r else "-" for c in ("circle", "random")]
            if "random" not in r:
                parts[1] += f" (rate {r['final_random_rate']:.2f} at {r['iterations']})"
            cells.append(" / ".join(parts))
        n = len(results[row])
        cells += [
            _fmt(_median_time(results[row], "circle"), ".1f"),
            _fmt(_median_time(results[row], "random"), ".1f"),
            f"{sum('random' in r for r in results[row])}/{n}",
            f"{statistics.median(r['wall_s'] for r in results[row]):.1f}",
            f"{statistics.median(r['cpu_s'] for r in results[row]):.1f}",
            f"{max(r['peak_rss_mb'] for r in results[row]):,.0f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append(
        f"(solved: final mean pairwise distance <= {SOLVED_DISTANCE} W; circle: the circle-start trajectory; "
        f"random: >= {random_threshold:g} of the 64 random starts; a '-' was not reached)"
    )
    return lines


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--rows",
        nargs="+",
        choices=list(ROWS),
        metavar="LEVER",
        help=f"levers to measure (default: all; with --solve: {', '.join(SOLVE_ROWS)}): {', '.join(ROWS)}",
    )
    parser.add_argument("--agents", type=int, nargs="+", default=[10], help="speed table: swarm sizes N")
    parser.add_argument("--envs", type=int, help="worlds per rollout (default: each row's env.num_envs)")
    parser.add_argument("--iterations", type=int, default=4, help="speed table: iterations per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="speed table: interleaved rounds")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra override for every row, e.g. --set env.options.culling='\"knn\"'",
    )
    parser.add_argument("--solve", action="store_true", help="time-to-solve table instead of the speed table")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="solve table: train.seed values")
    parser.add_argument("--eval-every", type=int, default=1, help="solve table: train.eval_every of every row")
    parser.add_argument(
        "--random-threshold",
        type=float,
        default=0.9,
        help="solve table: the random-start criterion and every row's stop (solved rate over the random starts)",
    )
    parser.add_argument("--in-process", action="store_true", help=argparse.SUPPRESS)  # tests: no child processes
    args = parser.parse_args(argv)
    args.rows = args.rows or (SOLVE_ROWS if args.solve else list(ROWS))
    for name, value in (
        ("--iterations", args.iterations),
        ("--rounds", args.rounds),
        ("--threads", args.threads),
        ("--eval-every", args.eval_every),
    ):
        if value < 1:
            parser.error(f"{name}: expected a positive number, got {value}")
    if not 0 < args.random_threshold <= 1:
        parser.error(f"--random-threshold: expected a rate in (0, 1], got {args.random_threshold}")
    extra = list(args.overrides)
    try:
        for row in args.rows:  # a bad override fails here, before any measurement
            make_row_config(row, extra + ([f"env.num_envs={args.envs}"] if args.envs else []))
    except ppo.ConfigError as e:
        parser.error(str(e))
    baseline = "thesis" if "thesis" in args.rows else None
    print(f"rendezvous, {args.threads} thread(s)" + (f", {' '.join(extra)}" if extra else ""), flush=True)
    if args.solve:
        extra += ([f"env.num_envs={args.envs}"] if args.envs else []) + [f"train.eval_every={args.eval_every}"]
        results: dict[str, list[dict[str, Any]]] = {row: [] for row in args.rows}
        for seed in args.seeds:  # seed by seed, every row in turn
            for row in args.rows:
                results[row].append(
                    run_isolated(
                        measure_solve, row, extra, seed, args.threads, args.random_threshold, in_process=args.in_process
                    )
                )
                r = results[row][-1]
                reached = [
                    f"{c} at iteration {r[c]['iteration']} ({r[c]['s']:.1f} s)" for c in ("circle", "random") if c in r
                ]
                print(
                    f"  {row}, seed {seed}: solved "
                    + (", ".join(reached) or f"neither in {r['iterations']} iterations")
                    + f" (wall {r['wall_s']:.1f} s)",
                    flush=True,
                )
        print("\n".join(solve_table(args.rows, results, args.random_threshold)))
        return
    for n in args.agents:
        speed: dict[str, list[dict[str, float]]] = {row: [] for row in args.rows}
        for _ in range(args.rounds):
            for row in args.rows:
                speed[row].append(
                    run_isolated(
                        measure_speed,
                        row,
                        extra,
                        n,
                        args.envs,
                        args.iterations,
                        args.threads,
                        in_process=args.in_process,
                    )
                )
        worlds = args.envs or make_row_config(args.rows[0], extra).env.num_envs
        print(
            f"\nN = {n}, {worlds} worlds x {make_row_config(args.rows[0], extra).ppo.num_steps} steps "
            f"(first row), medians of {args.rounds} rounds x {max(args.iterations - 1, 1)} iterations"
        )
        print("\n".join(speed_table(args.rows, speed, baseline)), flush=True)


if __name__ == "__main__":
    main()
