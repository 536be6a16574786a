"""Where one PPO iteration's time goes, at the peer benchmark's shape, for each of our rows.

For each of ``bench_vs_benchmarl``'s rows of ours on rendezvous (the thesis settings and the levers on top,
``--ours``), in one process on 1 thread: one warm-up iteration, then ``--iterations`` iterations whose CPU
time (``time.process_time``: robust to a loaded machine, the same as wall time on an idle one with one
thread) is split into

- rollout: env step (physics, rewards, the observation graphs), policy forward (``policy.act``),
  observation normalizer, the rest (buffers, reward scaling, statistics);
- update: forward (``policy.evaluate_actions``), backward, Adam step, the rest (GAE, minibatch
  gathering, the PPO loss, gradient clipping, statistics).

Usage, from the repository root::

    python -m bench.profile_iteration                            # every row of ours, 3 iterations each
    python -m bench.profile_iteration --ours thesis linear+share_gnn --iterations 5
    python -m bench.profile_iteration --quick                    # smoke run at a tiny shape
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import ppo  # noqa: E402
from bench.bench_vs_benchmarl import OURS, OURS_KEYS, PROOF_OF_CONCEPT, QUICK, Shape, ours_overrides  # noqa: E402

ROLLOUT_PARTS = ["env step", "policy forward", "obs normalizer"]
UPDATE_PARTS = ["forward", "backward", "Adam step"]


def _timed(obj: Any, name: str, totals: collections.Counter, part: str) -> Callable[[], None]:
    """Wrap ``obj.name`` so that its CPU time adds to ``totals[part]``; returns the undo."""
    original = getattr(obj, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.process_time()
        try:
            return original(*args, **kwargs)
        finally:
            totals[part] += time.process_time() - start

    setattr(obj, name, wrapper)
    return lambda: setattr(obj, name, original)


def profile(overrides: Sequence[str], shape: Shape, iterations: int) -> dict[str, float]:
    """CPU seconds per iteration: ``rollout``, ``update`` and their parts (see the module docstring)."""
    config = ppo.make_config("rendezvous", overrides=ours_overrides(shape, iterations + 1, seed=1, extra=overrides))
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = ppo.Trainer(config, run_dir, log=lambda _: None)
        trainer.update(trainer.rollout(0))  # warm-up
        totals: collections.Counter = collections.Counter()
        undo = [
            _timed(trainer.env, "step", totals, "env step"),
            _timed(trainer.policy, "act", totals, "policy forward"),
            _timed(trainer.obs_normalizer, "normalize", totals, "obs normalizer"),
            _timed(trainer.policy, "evaluate_actions", totals, "forward"),
            _timed(trainer.optimizer, "step", totals, "Adam step"),
            _timed(torch.Tensor, "backward", totals, "backward"),
        ]
        try:
            for i in range(iterations):
                start = time.process_time()
                data = trainer.rollout(i + 1)
                middle = time.process_time()
                trainer.update(data)
                totals["rollout"] += middle - start
                totals["update"] += time.process_time() - middle
        finally:
            for restore in undo:
                restore()
    out = {k: v / iterations for k, v in totals.items()}
    out["rollout rest"] = out["rollout"] - sum(out.get(p, 0.0) for p in ROLLOUT_PARTS)
    out["update rest"] = out["update"] - sum(out.get(p, 0.0) for p in UPDATE_PARTS)
    return out


def table(results: dict[str, dict[str, float]]) -> str:
    """Markdown: one row per variant, CPU s per iteration and each part's share of its phase."""
    parts = [("rollout", p) for p in ROLLOUT_PARTS + ["rollout rest"]] + [
        ("update", p) for p in UPDATE_PARTS + ["update rest"]
    ]
    head = ["row", "rollout s", "update s"] + [f"{phase}: {p.removeprefix(phase).strip() or p}" for phase, p in parts]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for label, r in results.items():
        cells = [label, f"{r['rollout']:.3f}", f"{r['update']:.3f}"]
        cells += [f"{r.get(p, 0.0):.3f} ({100 * r.get(p, 0.0) / r[phase]:.0f} %)" for phase, p in parts]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ours", nargs="+", choices=OURS_KEYS, default=OURS_KEYS, help="rows of ours (default all)")
    parser.add_argument("--iterations", type=int, default=3, help="timed iterations per row (default 3)")
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny shape, 1 iteration")
    args = parser.parse_args(argv)
    if args.iterations < 1:
        parser.error(f"--iterations: expected a positive number, got {args.iterations}")
    shape, iterations = (QUICK, 1) if args.quick else (PROOF_OF_CONCEPT, args.iterations)
    torch.set_num_threads(1)
    rows = [v for v in OURS if v.task == "rendezvous" and v.key in args.ours]
    results = {v.model: profile(v.overrides, shape, iterations) for v in rows}
    print(table(results))
    print(
        f"\nrendezvous, {shape.agents} agents, {shape.envs} worlds x {shape.steps} steps, {shape.epochs} epochs x "
        f"{shape.minibatches} minibatches, {shape.hops} hops of width {shape.latent}; CPU seconds per iteration "
        f"(process_time), mean of {iterations} iteration(s) after a warm-up, 1 thread."
    )


if __name__ == "__main__":
    main()
