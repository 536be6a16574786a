"""Agent-steps per second of the swarm envs (observation graphs included) side by side with VMAS.

What is timed: one ``env.step(actions)`` of ``B`` worlds x ``N`` agents with pre-drawn random actions,
which in swarm includes the dynamics, the reward and metrics, the autoreset and building the
observation graph (``GraphsTuple`` / ``HeteroGraphsTuple`` with edge features) for every world. VMAS
(``vmas.make_env("dispersion", num_envs=B, n_agents=N, continuous_actions=True)``, its closest
scenario that takes ``n_agents``: N agents and N food landmarks, no collisions) returns its flat
observations. ``agent-steps/s = B N / (seconds per step)``.

Large swarms (``--scale``, default N = 1000 and 10,000 in the full run): one world of rendezvous ("rdv") at the
thesis proof of concept's density (``W = 12 sqrt(N / 10)``: 10 agents on a 12 x 12 torus), with radius
culling (``r = 2``) and with kNN culling (``k = 8``), on the cell-list paths and the sampled or chunked
all-pairs reward (``pairwise_method="auto"``).

Rows per (B, N): swarm ``dispersion`` with each culling mode (``none``: everyone sees everyone,
``radius`` with ``r`` chosen so that an agent has about 8 neighbours on average, ``knn`` with ``k = 8``),
swarm ``pursuit`` (1 evader, no culling: the voronoi evader with the ``exact cell`` (``voronoi_grid=None``), with
the sampled ``grid 32`` cell (``voronoi_grid=32``), ma_envs' ``ridge`` evader, and with ``--compile-evader`` the
exact cell ``compiled`` (``compile_evader=True``; the first step, which compiles it, is timed separately and
printed)), swarm ``box_clustering`` ("boxes": 6
boxes of 2 clusters, no culling and radius culling; the push model, the cluster reward and the agent/box graph)
and VMAS. The variants of one (B, N) are built
together and timed interleaved (repetition by repetition), and medians are reported, so the ratios
compare like with like on a noisy machine. ``--compare-with DIR`` adds the rows of another copy
of the ``swarm`` package (e.g. a ``git worktree`` of an older commit) for before/after numbers.

Usage::

    python bench/bench_swarm.py            # B in {64, 1024} x N in {10, 20, 100}, plus N = 1000 (radius, B = 4)
    python bench/bench_swarm.py --quick    # B = 64, N in {10, 20}; a few seconds
    python bench/bench_swarm.py --no-vmas --threads 2
    # pursuit rows (and the compiled evader) at B = 1024, N = 10, thread CPU time:
    python -m bench.bench_swarm --batch 1024 --agents 10 --cullings none --no-large --no-boxes \
        --compile-evader --clock cpu
    python bench/bench_swarm.py --scale 1000 10000 --no-vmas --batch --agents   # only the large-swarm rows
    python bench/bench_swarm.py --pair-accuracy   # error of the sampled all-pairs reward (docs/swarm.md)

VMAS is skipped where it is not installed; its per-step cost grows with N^2 Python-level operations,
so rows whose single VMAS step exceeds ``--vmas-max-seconds`` are reported as ``skipped``, and N above
``--vmas-max-agents`` (default 200: building a 1000-agent VMAS dispersion alone took about 2 minutes here)
has no VMAS row.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional

import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import swarm  # noqa: E402

NEIGHBOURS = 8  # target mean number of neighbours for the radius and kNN rows
# the pursuit rows (1 evader, no culling): label, env options
PURSUIT_ROWS = (
    ("exact cell", {"voronoi_grid": None}),
    ("grid 32", {"voronoi_grid": 32}),
    ("ridge", {"evader_policy": "ridge"}),
)
COMPILED_OPTIONS = {"voronoi_grid": None, "compile_evader": True}


def load_package_copy(path: str, alias: str = "swarm_baseline") -> Any:
    """Import the ``swarm`` package found at ``path`` under another name (for before/after rows)."""
    init = Path(path) / "__init__.py"
    if not init.is_file():
        raise SystemExit(f"--compare-with: {init} does not exist (pass the folder holding swarm/__init__.py)")
    spec = importlib.util.spec_from_file_location(alias, init, submodule_search_locations=[str(Path(path))])
    module = importlib.util.module_from_spec(spec)
    sys.modules[alias] = module
    spec.loader.exec_module(module)
    return module


def culling_options(culling: str, num_agents: int, world_size: float) -> dict[str, Any]:
    if culling == "none":
        return {}
    if culling == "radius":
        # mean neighbours ~ pi r^2 N / W^2 = NEIGHBOURS
        r = world_size * math.sqrt(NEIGHBOURS / (math.pi * num_agents))
        return {"culling": "radius", "radius": min(r, 0.49 * world_size)}
    if culling == "knn":
        return {"culling": "knn", "k": NEIGHBOURS}
    raise ValueError(culling)


class Variant:
    """One row: a ``step()`` closure over a built env and a few pre-drawn actions."""

    def __init__(self, label: str, step: Callable[[int], Any]) -> None:
        self.label = label
        self.step = step
        self.times: list[float] = []
        self.skipped: Optional[str] = None


def swarm_variant(
    module: Any, label: str, task: str, B: int, N: int, culling: str, seed: int, **options: Any
) -> Variant:
    world = 100.0 if task == "pursuit" else 12.0
    env = module.make(task, num_envs=B, num_agents=N, seed=seed, **culling_options(culling, N, world), **options)
    env.reset(seed=seed)
    g = torch.Generator().manual_seed(seed)
    actions = [torch.rand(B, N, 2, generator=g) * 2 - 1 for _ in range(4)]
    return Variant(label, lambda i: env.step(actions[i % 4]))


def poc_density_variant(module: Any, label: str, N: int, culling: str, seed: int) -> Variant:
    """One world of rendezvous at the proof of concept's density (W = 12 sqrt(N / 10)), radius 2 or kNN 8."""
    options = {"culling": "radius", "radius": 2.0} if culling == "radius" else {"culling": "knn", "k": NEIGHBOURS}
    env = module.make("rendezvous", num_envs=1, num_agents=N, seed=seed, world_size=12.0 * math.sqrt(N / 10), **options)
    env.reset(seed=seed)
    g = torch.Generator().manual_seed(seed)
    actions = [torch.rand(1, N, 2, generator=g) * 2 - 1 for _ in range(4)]
    return Variant(label, lambda i: env.step(actions[i % 4]))


def pair_accuracy(sizes: tuple[int, ...] = (2000, 10000), partners: tuple[int, ...] = (8, 32, 128)) -> None:
    """Relative error of the sampled mean pairwise distance against the exact one, on three states and along
    a 24-step trajectory (agents at full speed, half toward the centre, half at random; W = 12 sqrt(N / 10))."""
    print("| N | partners (pairs) | uniform | circle | blob (std 0.05 W) | per-step change: median / max error |")
    print("|---|---|---|---|---|---|")
    for N in sizes:
        W = 12.0 * math.sqrt(N / 10)
        g = torch.Generator().manual_seed(0)
        states = [
            torch.rand(1, N, 2, generator=g) * W,
            swarm.circle_positions(N, W, W / 2, torch.device("cpu"), torch.float32)[None],
            swarm.wrap(W / 2 + 0.05 * W * torch.randn(1, N, 2, generator=g), W, True),
        ]
        moves = [0.5 * (torch.rand(1, N, 2, generator=g) * 2 - 1) for _ in range(24)]
        default = swarm.make("rendezvous", num_agents=N, pairwise_method="sampled").config.pairwise_partners
        for m in sorted(set(partners) | {default}):
            pairs = swarm.sample_pairs(N, m)

            def both(p: torch.Tensor, W: float = W, pairs: tuple = pairs) -> tuple[float, float]:
                exact = swarm.pair_means_chunked(p, W, True, ("x",))["x"]
                return float(exact), float(swarm.pair_means_sampled(p, W, True, ("x",), pairs)["x"])

            errors = [f"{s / e - 1:+.1e}" for e, s in map(both, states)]
            p, (e0, s0), changes = states[0], both(states[0]), []
            for move in moves:
                p = swarm.wrap(p + 0.24 * (move + 0.5 * torch.sign(W / 2 - p)), W, True)
                e1, s1 = both(p)
                changes.append(abs((s1 - s0) - (e1 - e0)) / abs(e1 - e0))
                e0, s0 = e1, s1
            label = f"{m} ({m * N:,})" + (", default" if m == default else "")
            print(
                f"| {N} | {label} | {' | '.join(errors)} | "
                f"{100 * statistics.median(changes):.1f} % / {100 * max(changes):.0f} % |"
            )


def vmas_variant(B: int, N: int, seed: int, max_seconds: float) -> Optional[Variant]:
    try:
        import vmas
    except ImportError:
        return None
    env = vmas.make_env("dispersion", num_envs=B, device="cpu", continuous_actions=True, n_agents=N, seed=seed)
    env.reset()
    g = torch.Generator().manual_seed(seed)
    actions = [[torch.rand(B, 2, generator=g) * 2 - 1 for _ in range(N)] for _ in range(4)]
    v = Variant("VMAS dispersion", lambda i: env.step(actions[i % 4]))
    t = time.perf_counter()
    v.step(0)
    if time.perf_counter() - t > max_seconds:
        v.skipped = f"skipped: one step took {time.perf_counter() - t:.1f} s"
    return v


#: the timer of time_variants (``--clock``): wall clock, or this thread's CPU time
clock: Callable[[], float] = time.perf_counter


def time_variants(variants: list[Variant], reps: int, steps: Optional[int], budget: float = 0.2) -> None:
    """Warm up, then ``reps`` rounds; in each round every variant runs its steps (interleaved).

    Each variant runs ``steps`` steps per round, or by default as many as take about ``budget`` seconds
    (at least 1), judged from its warm-up step.
    """
    active = [v for v in variants if v.skipped is None]
    counts = {}
    for v in active:
        v.step(1)
        t = clock()
        v.step(2)
        per = max(clock() - t, 1e-5)
        counts[v.label] = steps or max(1, min(50, int(budget / per)))
    for _ in range(reps):
        for v in active:
            n = counts[v.label]
            t = clock()
            for i in range(n):
                v.step(i)
            v.times.append((clock() - t) / n)


def main(argv: Optional[list[str]] = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="B = 64, N in {10, 20} only, fewer repetitions")
    p.add_argument("--batch", type=int, nargs="*", default=None, help="numbers of worlds B (default 64 1024)")
    p.add_argument("--agents", type=int, nargs="*", default=None, help="numbers of agents N (default 10 20 100)")
    p.add_argument("--cullings", nargs="*", default=["none", "radius", "knn"], choices=["none", "radius", "knn"])
    p.add_argument("--no-pursuit", action="store_true", help="leave out the pursuit rows")
    p.add_argument("--no-boxes", action="store_true", help="leave out the box clustering rows")
    p.add_argument("--no-large", action="store_true", help="leave out the N = 1000 radius rows and the --scale rows")
    p.add_argument(
        "--scale",
        type=int,
        nargs="*",
        default=None,
        help="N of the one-world rendezvous rows at the PoC density (default 1000 10000 in the full run)",
    )
    p.add_argument("--no-vmas", action="store_true")
    p.add_argument(
        "--vmas-max-seconds", type=float, default=10.0, help="report VMAS as skipped where its first step takes longer"
    )
    p.add_argument(
        "--vmas-max-agents",
        type=int,
        default=200,
        help="no VMAS rows above this N (building 1000 VMAS agents + landmarks took about 2 minutes here)",
    )
    p.add_argument(
        "--compare-with",
        default=None,
        metavar="DIR",
        help="another copy of the swarm package (its folder) to time side by side, e.g. the last commit's",
    )
    p.add_argument(
        "--steps", type=int, default=None, help="steps per repetition (default: about 0.2 s worth per variant)"
    )
    p.add_argument("--reps", type=int, default=None, help="repetitions (default 7, --quick 3)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument(
        "--clock",
        choices=["wall", "cpu"],
        default="wall",
        help="wall clock (default) or this thread's CPU time (less sensitive to other processes on a loaded machine)",
    )
    p.add_argument(
        "--compile-evader",
        action="store_true",
        help="add the pursuit row with compile_evader=True (its first step compiles the exact cell: about a minute)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--pair-accuracy",
        action="store_true",
        help="only print the error of the sampled all-pairs reward against the exact one",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    global clock
    clock = time.thread_time if args.clock == "cpu" else time.perf_counter
    if args.pair_accuracy:
        pair_accuracy()
        return
    batches = args.batch if args.batch is not None else ([64] if args.quick else [64, 1024])
    agents = args.agents if args.agents is not None else ([10, 20] if args.quick else [10, 20, 100])
    reps = args.reps or (3 if args.quick else 7)
    baseline = load_package_copy(args.compare_with) if args.compare_with else None

    grid = [(B, N, list(args.cullings)) for B in batches for N in agents]
    full = not (args.quick or args.no_large or args.agents is not None or args.batch is not None)
    if full:
        grid.append((4, 1000, ["radius"]))
        grid.append((16, 1000, ["radius"]))
    scale = args.scale if args.scale is not None else ([1000, 10000] if full else [])

    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); {args.clock} seconds per step are medians of "
        f"{reps} interleaved repetitions"
    )
    compile_notes: list[str] = []
    header = f"{'B':>5} {'N':>5}  {'variant':<28} {'ms/step':>9} {'agent-steps/s':>14} {'x VMAS':>7} {'x base':>7}"
    print(header)
    print("-" * len(header))
    results: dict[tuple[int, int, str], float] = {}
    for B, N, cullings in grid:
        variants: list[Variant] = []
        for c in cullings:
            variants.append(swarm_variant(swarm, f"swarm dispersion {c}", "dispersion", B, N, c, args.seed))
            if baseline is not None:
                variants.append(swarm_variant(baseline, f"  before: dispersion {c}", "dispersion", B, N, c, args.seed))
        if not args.no_pursuit and N <= 100:
            for label, options in PURSUIT_ROWS:
                for module, name in ((swarm, f"swarm pursuit {label}"), (baseline, f"  before: pursuit {label}")):
                    if module is not None:
                        variants.append(swarm_variant(module, name, "pursuit", B, N, "none", args.seed, **options))
            if args.compile_evader:
                t = time.perf_counter()
                v = swarm_variant(
                    swarm, "swarm pursuit exact compiled", "pursuit", B, N, "none", args.seed, **COMPILED_OPTIONS
                )
                v.step(0)  # the first step compiles the cell's kernel
                compile_notes.append(f"B = {B}, N = {N}: build + first step {time.perf_counter() - t:.1f} s")
                variants.append(v)
        if not args.no_boxes and N <= 100:
            for c in ("none", "radius"):
                variants.append(swarm_variant(swarm, f"swarm boxes {c}", "box_clustering", B, N, c, args.seed))
        vm = None
        if not args.no_vmas and args.vmas_max_agents >= N:
            vm = vmas_variant(B, N, args.seed, args.vmas_max_seconds)
        if vm is not None:
            variants.append(vm)
        time_variants(variants, reps, args.steps)
        vm_t = statistics.median(vm.times) if vm is not None and vm.times else None
        for v in variants:
            if v.skipped is not None:
                print(f"{B:>5} {N:>5}  {v.label:<28} {v.skipped}")
                continue
            sec = statistics.median(v.times)
            results[(B, N, v.label)] = sec
            ratio = f"{vm_t / sec:7.2f}" if vm_t is not None else "      -"
            base = "      -"
            if baseline is not None and v.label.startswith("swarm "):
                before = [w for w in variants if w.label == "  before: " + v.label[len("swarm ") :]]
                if before and before[0].times:
                    base = f"{statistics.median(before[0].times) / sec:7.2f}"
            print(f"{B:>5} {N:>5}  {v.label:<28} {sec * 1e3:9.2f} {B * N / sec:14,.0f} {ratio} {base}")
        print()

    for N in scale:  # one world at the proof of concept's density
        variants = []
        for c in ("radius", "knn"):
            variants.append(poc_density_variant(swarm, f"swarm rdv {c} PoC dens.", N, c, args.seed))
            if baseline is not None:
                variants.append(poc_density_variant(baseline, f"  before: rdv {c} PoC dens.", N, c, args.seed))
        time_variants(variants, reps, args.steps)
        for v in variants:
            sec = statistics.median(v.times)
            base = "      -"
            if baseline is not None and v.label.startswith("swarm "):
                before = [w for w in variants if w.label == "  before: " + v.label[len("swarm ") :]]
                base = f"{statistics.median(before[0].times) / sec:7.2f}"
            print(f"{1:>5} {N:>5}  {v.label:<28} {sec * 1e3:9.2f} {N / sec:14,.0f}       - {base}")
        print()

    for note in compile_notes:
        print(f"compile_evader (wall clock, includes compiling the cell's kernel): {note}")
    # growth with N at fixed B: time per step relative to the smallest N
    print("cost growth with N (ms/step relative to the smallest N at the same B; N^1 would be linear):")
    labels = sorted({lab for (_, _, lab) in results if not lab.startswith("  before")})
    for B in batches:
        for lab in labels:
            row = [(N, results.get((B, N, lab))) for N in agents]
            row = [(N, t) for N, t in row if t is not None]
            if len(row) < 2:
                continue
            n0, t0 = row[0]
            cells = "  ".join(f"N={N}: {t / t0:6.1f}x" for N, t in row)
            print(f"  B={B:<5} {lab:<28} {cells}")


if __name__ == "__main__":
    main()
