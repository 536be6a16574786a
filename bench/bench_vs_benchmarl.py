"""Peer benchmark: this project's PPO trainer against BenchMARL's IPPO / MAPPO with a PyG GNN.

Both sides train at the thesis proof-of-concept shape: 10 agents, 64 worlds x 24 steps per
iteration (1536 graphs = 15,360 agent-steps), 4 epochs x 4 minibatches of 384 graphs, 2 GNN
layers (hops) of width 16. Each run is its own subprocess on 1 thread (``OMP_NUM_THREADS=1``,
``MKL_NUM_THREADS=1`` and ``torch.set_num_threads(1)``); the systems alternate round by round
(``--rounds``), and each run's first (warm-up) iteration is dropped. Agent-steps/s of one run =
agent-steps per iteration / median iteration time, where each system times its own iterations:

- ours: ``python -m ppo train rendezvous`` (and ``dispersion``), ``rollout_s + update_s`` of its
  metrics.csv (no evaluation, plots, TensorBoard or progress bar during training);
- BenchMARL on VMAS dispersion: its own ``timers/iteration_time`` (collection + training, CSV
  logger; no evaluation, rendering or checkpoints), for IPPO and MAPPO with GraphConv and IPPO with
  GATv2Conv. The settings mapped from ours are printed under the table.

The table gives the median over rounds, the min-max over rounds and the ratio to BenchMARL IPPO +
GraphConv. BenchMARL runs in its own venv (``--benchmarl-python``), never in the project's env.
Build it once (torch first, then the rest with torch pinned)::

    python -m venv /work/venvs/benchmarl
    /work/venvs/benchmarl/bin/pip install torch==2.13.0
    echo "torch==2.13.0" > /tmp/benchmarl-constraints.txt
    /work/venvs/benchmarl/bin/pip install -c /tmp/benchmarl-constraints.txt benchmarl==1.5.2 torchrl==0.11.1 \\
        tensordict==0.11.0 vmas torch_geometric torchvision==0.28.0

(benchmarl 1.5.2 needs torchrl < 0.12). Usage, from the repository root::

    python -m bench.bench_vs_benchmarl                     # 3 rounds at the proof-of-concept shape
    python -m bench.bench_vs_benchmarl --rounds 5 --iterations 8
    python -m bench.bench_vs_benchmarl --quick             # smoke run at a tiny shape
    python -m bench.bench_vs_benchmarl --systems ours      # this project only (no venv needed)
    python -m bench.bench_vs_benchmarl --ours thesis linear # some of our rows (levers) only

Our rows: the thesis settings (``thesis``, on rendezvous and dispersion), and levers on top of them at the
same shape: ``share_gnn`` (one GNN for actor and critic), ``linear`` (``policy.message = "linear"``:
GraphConv hops, messages linear in sender and edge features), ``linear_edge_mlp`` (the same with the edges
encoded once by an MLP) and their ``+share_gnn`` combinations.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import glob
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BENCHMARL_PYTHON = "/work/venvs/benchmarl/bin/python"
RESULT_MARK = "BENCHMARL_RESULT "  # the child's last stdout line: this mark, then its timings as JSON
VENV_RECIPE = (
    "python -m venv /work/venvs/benchmarl && /work/venvs/benchmarl/bin/pip install torch==2.13.0 && "
    "echo torch==2.13.0 > /tmp/benchmarl-constraints.txt && /work/venvs/benchmarl/bin/pip install "
    "-c /tmp/benchmarl-constraints.txt benchmarl==1.5.2 torchrl==0.11.1 tensordict==0.11.0 vmas "
    "torch_geometric torchvision==0.28.0"
)


@dataclasses.dataclass(frozen=True)
class Shape:
    """The training shape both systems run: one iteration = ``envs x steps`` graphs of ``agents`` nodes."""

    agents: int = 10
    envs: int = 64
    steps: int = 24  # per world per iteration, = the episode length (one episode per rollout)
    epochs: int = 4
    minibatches: int = 4
    hops: int = 2  # message-passing layers
    latent: int = 16

    @property
    def minibatch_graphs(self) -> int:
        return self.envs * self.steps // self.minibatches

    @property
    def agent_steps(self) -> int:
        return self.agents * self.envs * self.steps


PROOF_OF_CONCEPT = Shape()
QUICK = Shape(agents=4, envs=8, steps=8, epochs=1, minibatches=2, hops=1, latent=8)


# (task, label) of our rows; (algorithm, PyG conv class) of BenchMARL's. The first BenchMARL row is
# the reference of the ratio column.
@dataclasses.dataclass(frozen=True)
class OursVariant:
    """One of our rows: a task and the policy overrides of a lever on top of the thesis settings."""

    key: str  # the name --ours selects it by
    task: str
    model: str  # the table's model column
    overrides: tuple[str, ...] = ()


OURS = [
    OursVariant("thesis", "rendezvous", "GNN, edge MLP (thesis)"),
    OursVariant("thesis", "dispersion", "GNN, edge MLP (thesis)"),
    OursVariant("share_gnn", "rendezvous", "GNN, edge MLP, share_gnn", ("policy.share_gnn=true",)),
    OursVariant("linear", "rendezvous", "GNN, linear messages", ("policy.message=linear",)),
    OursVariant(
        "linear+share_gnn",
        "rendezvous",
        "GNN, linear messages, share_gnn",
        ("policy.message=linear", "policy.share_gnn=true"),
    ),
    OursVariant("linear_edge_mlp", "rendezvous", "GNN, linear messages, edge MLP", ("policy.message=linear_edge_mlp",)),
    OursVariant(
        "linear_edge_mlp+share_gnn",
        "rendezvous",
        "GNN, linear messages, edge MLP, share_gnn",
        ("policy.message=linear_edge_mlp", "policy.share_gnn=true"),
    ),
]
OURS_KEYS = list(dict.fromkeys(v.key for v in OURS))
BENCHMARL = [("ippo", "GraphConv"), ("mappo", "GraphConv"), ("ippo", "GATv2Conv")]
BENCHMARL_KEYS = [f"{algorithm}+{conv}" for algorithm, conv in BENCHMARL]


def cpu_clock() -> object:
    """The ``time`` module with ``time``, ``perf_counter`` and ``monotonic`` reading the process CPU time.

    ``--clock cpu`` puts it in place of the ``time`` module of our trainer (``ppo.train``) and of BenchMARL's
    experiment loop, so that each system's own iteration timers count the CPU time of its (one-thread)
    process: on a loaded machine the time spent waiting for a core is left out; on an idle one the clocks
    agree."""
    import types

    clock = types.SimpleNamespace(**{k: getattr(time, k) for k in dir(time) if not k.startswith("__")})
    clock.time = clock.perf_counter = clock.monotonic = time.process_time
    return clock


# `python -c` program: `python -m ppo ARGS` with ppo.train's clock replaced by what cpu_clock() gives
OURS_WITH_CPU_CLOCK = (
    "import runpy, sys, time, types; import ppo.train; "
    "clock = types.SimpleNamespace(**{k: getattr(time, k) for k in dir(time) if not k.startswith('__')}); "
    "clock.time = clock.perf_counter = clock.monotonic = time.process_time; "
    "ppo.train.time = clock; sys.argv[0] = 'ppo'; runpy.run_module('ppo', run_name='__main__')"
)


def one_thread_env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def fail(message: str) -> None:
    """Stop with a one-line error (no traceback)."""
    raise SystemExit(f"error: {message}")


def last_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1].strip() if lines else "(no output)"


# ----------------------------------------------------------------------------- ours


def ours_overrides(shape: Shape, iterations: int, seed: int, extra: Sequence[str] = ()) -> list[str]:
    from bench.bench_ppo import timing_overrides  # the project's own timing settings, in one place

    return timing_overrides(shape.agents, shape.envs, iterations, threads=1) + [
        f"ppo.num_steps={shape.steps}",
        f"env.options.max_steps={shape.steps}",
        f"ppo.update_epochs={shape.epochs}",
        f"ppo.num_minibatches={shape.minibatches}",
        f"policy.num_hops={shape.hops}",
        f"policy.latent_size={shape.latent}",
        # the mapped settings below: separate actor and critic GNNs and plain value targets, as BenchMARL's
        # separate policy and critic models (the rendezvous preset shares one GNN and normalizes values)
        "policy.share_gnn=false",
        "ppo.normalize_value=false",
        f"train.seed={seed}",
        *extra,  # the row's lever (OURS), after the thesis settings
    ]


def run_ours(
    task: str, shape: Shape, iterations: int, seed: int, extra: Sequence[str] = (), clock: str = "wall"
) -> dict[str, list[float]]:
    """``python -m ppo train TASK`` (``extra``: the row's overrides) in a subprocess; per-iteration seconds
    from its metrics.csv, the first (warm-up) iteration dropped: ``{"collection": [...], "update": [...]}``."""
    with tempfile.TemporaryDirectory(prefix="bench_vs_benchmarl_") as tmp:
        out = os.path.join(tmp, "run")
        start = ["-m", "ppo"] if clock == "wall" else ["-c", OURS_WITH_CPU_CLOCK]
        command = [sys.executable, *start, "train", task, "--out", out]
        for override in ours_overrides(shape, iterations, seed, extra):
            command += ["--set", override]
        done = subprocess.run(command, cwd=REPO, env=one_thread_env(), capture_output=True, text=True, check=False)
        if done.returncode != 0:
            fail(f"python -m ppo train {task} exited {done.returncode}: {last_line(done.stderr)}")
        with open(os.path.join(out, "metrics.csv"), newline="") as f:
            rows = list(csv.DictReader(f))[1:]
    return {"collection": [float(r["rollout_s"]) for r in rows], "update": [float(r["update_s"]) for r in rows]}


# ----------------------------------------------------------------------------- BenchMARL


def check_benchmarl_python(path: str | None) -> str:
    """The venv's python that imports benchmarl, or a one-line error that says how to build the venv."""
    python = path or DEFAULT_BENCHMARL_PYTHON
    if not os.path.isfile(python):
        fail(
            f"--benchmarl-python: {python} does not exist; build BenchMARL's venv with: {VENV_RECIPE} "
            "(see python -m bench.bench_vs_benchmarl --help), or pass --systems ours"
        )
    done = subprocess.run(
        [python, "-c", "import benchmarl, torch_geometric, vmas"], capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        fail(
            f"--benchmarl-python: {python} cannot import benchmarl, torch_geometric and vmas "
            f"({last_line(done.stderr)}); build the venv with: {VENV_RECIPE}"
        )
    return python


def run_benchmarl(
    python: str, algorithm: str, conv: str, shape: Shape, iterations: int, seed: int, clock: str = "wall"
) -> dict[str, list[float]]:
    """One BenchMARL experiment in the venv's python (this file's ``--benchmarl-child`` mode); its own
    per-iteration timers, the first (warm-up) iteration dropped."""
    with tempfile.TemporaryDirectory(prefix="bench_vs_benchmarl_") as tmp:
        spec = {
            "algorithm": algorithm,
            "conv": conv,
            "shape": dataclasses.asdict(shape),
            "iterations": iterations,
            "seed": seed,
            "save_folder": tmp,
            "clock": clock,
        }
        done = subprocess.run(
            [python, str(Path(__file__).resolve()), "--benchmarl-child", json.dumps(spec)],
            cwd=tmp,
            env=one_thread_env(),
            capture_output=True,
            text=True,
            check=False,
        )
    lines = [line for line in done.stdout.splitlines() if line.startswith(RESULT_MARK)]
    if done.returncode != 0 or not lines:
        fail(f"BenchMARL {algorithm} + {conv} exited {done.returncode}: {last_line(done.stderr)}")
    timers = json.loads(lines[-1][len(RESULT_MARK) :])
    return {k: v[1:] for k, v in timers.items()}


def benchmarl_child(spec: dict) -> None:
    """Runs in BenchMARL's venv: one experiment on VMAS dispersion; prints its per-iteration timers."""
    import torch
    import torch_geometric
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.environments import VmasTask
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import GnnConfig, MlpConfig, SequenceModelConfig
    from torch import nn

    torch.set_num_threads(1)
    shape = Shape(**spec["shape"])
    conv = getattr(torch_geometric.nn.conv, spec["conv"])
    # GraphConv aggregates by mean like our GNN (BenchMARL's default is add); GATv2Conv: 1 head.
    conv_kwargs = {"aggr": "mean"} if spec["conv"] == "GraphConv" else {}

    def gnn_layer() -> GnnConfig:  # one message-passing layer on the fully connected agent graph
        return GnnConfig(
            topology="full",
            self_loops=False,
            gnn_class=conv,
            gnn_kwargs=dict(conv_kwargs),
            position_key=None,
            pos_features=0,
            velocity_key=None,
            vel_features=0,
            exclude_pos_from_node_features=False,
            edge_radius=None,
        )

    def mlp(hidden: list[int]) -> MlpConfig:
        return MlpConfig(num_cells=hidden, activation_class=nn.Tanh, layer_class=nn.Linear)

    # Like ours: linear encoder -> `hops` GNN layers of width `latent` -> head MLP with one hidden layer.
    decentralised = SequenceModelConfig(
        model_configs=[mlp([])] + [gnn_layer() for _ in range(shape.hops)] + [mlp([shape.latent])],
        intermediate_sizes=[shape.latent] * (shape.hops + 1),
    )
    # MAPPO's centralised critic: a GNN must come first there and mean-pools the agents, so one GNN layer.
    centralised = SequenceModelConfig(
        model_configs=[gnn_layer(), mlp([shape.latent])], intermediate_sizes=[shape.latent]
    )

    config = ExperimentConfig.get_from_yaml()
    frames = shape.envs * shape.steps
    for key, value in {
        "sampling_device": "cpu",
        "train_device": "cpu",
        "buffer_device": "cpu",
        "share_policy_params": True,
        "prefer_continuous_actions": True,
        "collect_with_grad": False,
        "parallel_collection": False,
        "gamma": 0.99,
        "lr": 1e-3,
        "adam_eps": 1e-5,
        "clip_grad_norm": True,
        "clip_grad_val": 0.5,
        "max_n_iters": spec["iterations"],
        "max_n_frames": None,
        "on_policy_collected_frames_per_batch": frames,
        "on_policy_n_envs_per_worker": shape.envs,
        "on_policy_minibatch_size": frames // shape.minibatches,
        "on_policy_n_minibatch_iters": shape.epochs,
        "evaluation": False,
        "render": False,
        "loggers": ["csv"],
        "create_json": False,
        "checkpoint_interval": 0,
        "checkpoint_at_end": False,
        "save_folder": spec["save_folder"],
    }.items():
        setattr(config, key, value)
    algorithm = (IppoConfig if spec["algorithm"] == "ippo" else MappoConfig).get_from_yaml()
    algorithm.lmbda, algorithm.critic_coef, algorithm.clip_epsilon, algorithm.entropy_coef = 0.95, 0.5, 0.2, 0.0
    task = VmasTask.DISPERSION.get_from_yaml()
    task.config.update(n_agents=shape.agents, n_food=shape.agents, max_steps=shape.steps)
    experiment = Experiment(
        task=task,
        algorithm_config=algorithm,
        model_config=decentralised,
        critic_model_config=centralised if spec["algorithm"] == "mappo" else decentralised,
        seed=spec["seed"],
        config=config,
    )
    if spec.get("clock") == "cpu":
        import benchmarl.experiment.experiment as loop  # its iteration timers read time.time()

        loop.time = cpu_clock()  # type: ignore[assignment]
    experiment.run()

    def timer(name: str) -> list[float]:  # the CSV logger's scalars/<name>.csv: "iteration,value" lines
        (path,) = glob.glob(os.path.join(spec["save_folder"], "**", "scalars", f"timers_{name}.csv"), recursive=True)
        with open(path, newline="") as f:
            return [float(value) for _, value in csv.reader(f)]

    print(
        RESULT_MARK
        + json.dumps(
            {
                "collection": timer("collection_time"),
                "update": timer("training_time"),
                "iteration": timer("iteration_time"),
            }
        )
    )


def benchmarl_versions(python: str) -> str:
    code = (
        "import importlib.metadata as m; print(', '.join(f'{p} {m.version(p)}' for p in "
        "('benchmarl', 'torchrl', 'tensordict', 'vmas', 'torch_geometric', 'torch')))"
    )
    return subprocess.run([python, "-c", code], capture_output=True, text=True, check=False).stdout.strip()


# ----------------------------------------------------------------------------- table


@dataclasses.dataclass
class Row:
    system: str
    task: str
    algorithm: str
    model: str
    rates: list[float] = dataclasses.field(default_factory=list)  # agent-steps/s, one per round
    collection: list[float] = dataclasses.field(default_factory=list)  # median seconds per iteration, per round
    update: list[float] = dataclasses.field(default_factory=list)
    overrides: tuple[str, ...] = ()  # ours: the lever's config overrides

    @property
    def label(self) -> str:
        return f"{self.system} {self.algorithm} + {self.model}"

    def add_round(self, timers: dict[str, list[float]], agent_steps: int) -> None:
        if not timers["collection"]:
            fail("--iterations: need at least 2 (the first, warm-up, iteration is dropped)")
        iteration = timers.get("iteration") or [c + u for c, u in zip(timers["collection"], timers["update"])]
        self.rates.append(agent_steps / statistics.median(iteration))
        self.collection.append(statistics.median(timers["collection"]))
        self.update.append(statistics.median(timers["update"]))


def table(rows: list[Row]) -> str:
    reference = next((r for r in rows if (r.system, r.algorithm, r.model) == ("BenchMARL", "IPPO", "GraphConv")), None)
    lines = [
        (
            "| system | task | algorithm | model | agent-steps/s (median) | min-max over rounds "
            "| collection s/it | update s/it | ratio to BenchMARL IPPO + GraphConv |"
        ),
        "|---|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        rate = statistics.median(r.rates)
        ratio = f"{rate / statistics.median(reference.rates):.2f}x" if reference else "-"
        lines.append(
            f"| {r.system} | {r.task} | {r.algorithm} | {r.model} | {rate:,.0f} "
            f"| {min(r.rates):,.0f}-{max(r.rates):,.0f} | {statistics.median(r.collection):.3f} "
            f"| {statistics.median(r.update):.3f} | {ratio} |"
        )
    return "\n".join(lines)


def settings(shape: Shape, iterations: int, rounds: int, versions: str) -> str:
    mb = shape.minibatch_graphs
    text = [
        (
            f"Shape: {shape.agents} agents, {shape.envs} worlds x {shape.steps} steps per iteration "
            f"({shape.agent_steps:,} agent-steps), {shape.epochs} epochs x {shape.minibatches} minibatches of {mb} "
            f"graphs, {shape.hops} GNN layers of width {shape.latent}; {rounds} interleaved round(s), {iterations} "
            "iterations per run (first dropped), 1 thread per run."
        ),
        (
            f"ours: python -m ppo train TASK --set {' --set '.join(ours_overrides(shape, iterations, seed=1))}; "
            "actor and critic each: linear encoder, graphblocks GraphNetwork hops (edge MLP + node MLP, residual, "
            f"mean), head MLP [{shape.latent}]; one value per world; time = rollout_s + update_s of metrics.csv."
        ),
        (
            "ours, levers on top (same shape): share_gnn = --set policy.share_gnn=true (one encoder + GNN for "
            "actor and critic); linear messages = --set policy.message=linear (graphblocks GraphConv hops: "
            "messages linear in sender and edge features, mean-aggregated, then the node MLP; no per-edge "
            "model, O(N) on the fully connected worlds; the class of BenchMARL's GraphConv); linear messages, "
            "edge MLP = --set policy.message=linear_edge_mlp (the same, the edges encoded once per forward pass "
            "by an MLP of their own features)."
        ),
    ]
    if versions:
        text.append(
            f"BenchMARL ({versions}): VMAS dispersion, n_agents = n_food = {shape.agents}, max_steps {shape.steps}; "
            f"on_policy_n_envs_per_worker {shape.envs}, collected_frames_per_batch {shape.envs * shape.steps}, "
            f"minibatch_size {mb}, n_minibatch_iters {shape.epochs} (= epochs; "
            f"{shape.minibatches} minibatches each); share_policy_params, share_param_critic; "
            f"policy and IPPO critic: Mlp(num_cells=[]) = Linear(obs -> {shape.latent}), {shape.hops} x Gnn "
            f"(topology full, no self loops; GraphConv aggr mean | GATv2Conv 1 head) {shape.latent} -> "
            f"{shape.latent}, Mlp [{shape.latent}] tanh; MAPPO critic: Gnn(obs -> {shape.latent}, mean-pooled "
            f"over agents) + Mlp [{shape.latent}] (a centralised critic allows one GNN layer, first); "
            "lr 1e-3, adam_eps 1e-5, clip_grad_norm 0.5, gamma 0.99, lmbda 0.95, clip_epsilon 0.2, "
            "critic_coef 0.5, entropy 0, TanhNormal (its default); evaluation, rendering, checkpoints off; "
            "time = its timers/iteration_time (collection + training)."
        )
    return "\n".join(text)


# ----------------------------------------------------------------------------- main


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    parser.add_argument(
        "--iterations", type=int, default=6, help="PPO iterations per run; the first (warm-up) is dropped (default 6)"
    )
    parser.add_argument("--systems", nargs="+", choices=("ours", "benchmarl"), default=["ours", "benchmarl"])
    parser.add_argument(
        "--ours",
        nargs="+",
        choices=OURS_KEYS,
        default=OURS_KEYS,
        help=f"our rows to run (default all): {', '.join(OURS_KEYS)}",
    )
    parser.add_argument(
        "--benchmarl",
        nargs="+",
        choices=BENCHMARL_KEYS,
        default=BENCHMARL_KEYS,
        help=f"BenchMARL's rows to run (default all; the ratio column needs {BENCHMARL_KEYS[0]}): "
        + ", ".join(BENCHMARL_KEYS),
    )
    parser.add_argument("--benchmarl-python", help=f"python of BenchMARL's venv (default {DEFAULT_BENCHMARL_PYTHON})")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="what each system's iteration timers read: the wall clock (default), or the CPU time of its "
        "one-thread process (for a loaded machine: waiting for a core is left out)",
    )
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny shape, 1 round, 3 iterations")
    parser.add_argument("--benchmarl-child", help=argparse.SUPPRESS)  # internal: run one experiment in the venv
    args = parser.parse_args(argv)
    if args.quick:
        args.rounds, args.iterations = 1, 3
    if args.rounds < 1:
        parser.exit(2, f"error: --rounds: need at least 1, got {args.rounds}\n")
    if args.iterations < 2:
        parser.exit(2, f"error: --iterations: need at least 2 (the first is dropped), got {args.iterations}\n")
    return args


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    if args.benchmarl_child:
        benchmarl_child(json.loads(args.benchmarl_child))
        return
    shape = QUICK if args.quick else PROOF_OF_CONCEPT
    python = check_benchmarl_python(args.benchmarl_python) if "benchmarl" in args.systems else None
    ours = [v for v in OURS if v.key in args.ours] if "ours" in args.systems else []
    rows = [Row("ours", v.task, "PPO", v.model, overrides=v.overrides) for v in ours] + (
        [
            Row("BenchMARL", "VMAS dispersion", alg.upper(), conv)
            for alg, conv in BENCHMARL
            if f"{alg}+{conv}" in args.benchmarl
        ]
        if python
        else []
    )
    load_before = os.getloadavg()[0]
    start = time.perf_counter()
    for round_index in range(args.rounds):
        for row in rows:
            print(f"round {round_index + 1}/{args.rounds}: {row.label} on {row.task}", file=sys.stderr, flush=True)
            if row.system == "ours":
                timers = run_ours(row.task, shape, args.iterations, args.seed, row.overrides, args.clock)
            else:
                algorithm, conv = row.algorithm.lower(), row.model
                timers = run_benchmarl(python, algorithm, conv, shape, args.iterations, args.seed, args.clock)
            row.add_round(timers, shape.agent_steps)
        if round_index + 1 < args.rounds:  # the table so far, so that an interrupted run still tells something
            print(f"after round {round_index + 1}:\n{table(rows)}", file=sys.stderr, flush=True)
    print(table(rows))
    print()
    print(settings(shape, args.iterations, args.rounds, benchmarl_versions(python) if python else ""))
    if args.clock == "cpu":
        print("Clock: CPU time of each one-thread process (--clock cpu), not wall time.")
    print(
        f"Wall time {time.perf_counter() - start:.0f} s; 1-minute load average {load_before:.1f} before, "
        f"{os.getloadavg()[0]:.1f} after ({os.cpu_count()} cores)."
    )


if __name__ == "__main__":
    main()
