"""Where the time of one pursuit step goes, per evader rule, next to VMAS dispersion (thread CPU time).

Each env method of the step (and the evader's own functions) is wrapped with a timer; the evader rules
(voronoi with the sampled cell, with the exact cell, and the ridge evader) and VMAS dispersion are stepped
in interleaved rounds, and the medians per step are printed. Thread CPU time, not wall time, so the numbers
are less sensitive to other processes (still not insensitive: they share the caches). Nested parts are
included in their callers (``voronoi_directions`` within ``task_pre_move``).

Usage::

    python -m bench.profile_pursuit                 # B = 1024, N = 10, 7 rounds
    python -m bench.profile_pursuit --batch 64 --agents 20 --rounds 3 --no-vmas
    python -m bench.profile_pursuit --compile-evader   # also the compiled exact cell (compiles first: ~1 min)
"""

from __future__ import annotations

import argparse
import collections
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
import swarm.evaders as evaders  # noqa: E402
import swarm.pursuit as pursuit  # noqa: E402

RULES: dict[str, dict[str, Any]] = {
    "sampled cell": {"voronoi_grid": 32},
    "exact cell": {"voronoi_grid": None},
    "ridge": {"evader_policy": "ridge"},
}
COMPILED_RULE = {"exact compiled": {"voronoi_grid": None, "compile_evader": True}}
ENV_PARTS = ("_check_actions", "task_pre_move", "task_outcome", "observe", "_agent_edges", "_pair_planes", "_bipartite")
EVADER_PARTS = ("polygon_walk", "halfplane_polygon", "_grid_centroids", "_torus_images", "_compiled_cells")
COMPILED_CALLS = ("_torus_images",)  # called inside swarm.evaders.fixed_walk_cells


def main(argv: Optional[list[str]] = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--steps", type=int, default=6, help="steps per variant and round")
    p.add_argument("--no-vmas", action="store_true")
    p.add_argument("--compile-evader", action="store_true", help="add the exact cell with compile_evader=True")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    spent: dict[str, float] = collections.defaultdict(float)

    def timed(f: Callable[..., Any], label: str) -> Callable[..., Any]:
        def g(*a: Any, **k: Any) -> Any:
            t = time.thread_time()
            try:
                return f(*a, **k)
            finally:
                spent[label] += time.thread_time() - t

        return g

    # a timer inside the compiled cell would break its graph: with --compile-evader the functions it calls are not timed
    parts = [name for name in EVADER_PARTS if not (args.compile_evader and name in COMPILED_CALLS)]
    saved = [(evaders, name, getattr(evaders, name)) for name in parts]
    saved += [(pursuit, name, getattr(pursuit, name)) for name in ("voronoi_directions", "ridge_directions")]
    try:
        for module, name, f in saved:
            setattr(module, name, timed(f, f"  evader: {name}"))
        run(args, timed, spent)
    finally:  # the module functions as they were
        for module, name, f in saved:
            setattr(module, name, f)


def run(args: argparse.Namespace, timed: Callable[..., Any], spent: dict[str, float]) -> None:
    B, N = args.batch, args.agents
    steppers: dict[str, Callable[[int], Any]] = {}
    for rule, options in {**RULES, **(COMPILED_RULE if args.compile_evader else {})}.items():
        env = swarm.make("pursuit", num_envs=B, num_agents=N, seed=0, world_size=100.0, **options)
        env.reset(seed=0)
        for name in ENV_PARTS:
            setattr(env, name, timed(getattr(env, name), name))
        g = torch.Generator().manual_seed(0)
        actions = [torch.rand(B, N, 2, generator=g) * 2 - 1 for _ in range(4)]
        steppers[rule] = lambda i, env=env, actions=actions: env.step(actions[i % 4])
    if not args.no_vmas:
        try:
            import vmas

            venv = vmas.make_env("dispersion", num_envs=B, device="cpu", continuous_actions=True, n_agents=N, seed=0)
            venv.reset()
            vactions = [[torch.rand(B, 2) * 2 - 1 for _ in range(N)] for _ in range(4)]
            steppers["VMAS dispersion"] = lambda i: venv.step(vactions[i % 4])
        except ImportError:
            print("VMAS is not installed: no VMAS row")
    results: dict[str, dict[str, list[float]]] = {k: collections.defaultdict(list) for k in steppers}
    for step in steppers.values():
        step(0)
    for _ in range(args.rounds):
        for label, step in steppers.items():
            spent.clear()
            t = time.thread_time()
            for i in range(args.steps):
                step(i)
            results[label]["step"].append((time.thread_time() - t) / args.steps)
            for k, v in spent.items():
                results[label][k].append(v / args.steps)
    vm = statistics.median(results["VMAS dispersion"]["step"]) if "VMAS dispersion" in results else None
    print(f"B = {B}, N = {N}, 1 thread; thread CPU ms per step, medians of {args.rounds} interleaved rounds")
    for label, parts in results.items():
        step_ms = statistics.median(parts["step"])
        ratio = f" ({vm / step_ms:.2f}x VMAS)" if vm is not None else ""
        print(f"{label}: {step_ms * 1e3:.2f} ms/step{ratio}")
        for k, v in sorted(parts.items(), key=lambda kv: -statistics.median(kv[1])):
            if k != "step":
                print(f"    {k:34} {statistics.median(v) * 1e3:7.2f} ms")


if __name__ == "__main__":
    main()
