"""Agent-steps per second of whole PPO iterations, split into rollout and update.

For each swarm size N (default 10, 20, 100) this trains ``--iterations`` iterations of the
rendezvous preset (the thesis proof of concept: torus of side 12, 24-step episodes, no culling,
2 hops, latent 16, separate actor and critic GNNs) with N agents and ``--envs`` worlds, and prints
the median over the iterations after the first (warm-up) of:

- rollout: stepping the env, normalizing the observation graphs, sampling actions;
- update: GAE and ``update_epochs x num_minibatches`` minibatch steps of the PPO loss;
- agent-steps/s of the whole iteration = num_steps * worlds * N / iteration time.

``--compile`` adds a row per N with ``policy.compile = true`` (the trunks under ``torch.compile``);
its first iteration, which compiles, is dropped like the warm-up, and the compile time is printed.

Nothing is written except a temporary run directory. Usage::

    python bench/bench_ppo.py                       # N = 10, 20, 100; 64 worlds; 1 thread
    python bench/bench_ppo.py --agents 10 --iterations 5 --threads 2
    python bench/bench_ppo.py --envs 16 --set env.options.culling='"knn"' --set env.options.k=8
    python bench/bench_ppo.py --agents 10 20 --envs 16 --iterations 5 --compile   # eager vs compiled
"""

from __future__ import annotations

import argparse
import statistics
import tempfile

import torch

import ppo


def timing_overrides(num_agents: int, num_envs: int, iterations: int, threads: int) -> list[str]:
    """Config overrides of a timing run: this swarm size and world count, nothing written or shown during
    training (no periodic evaluation, plots, TensorBoard, progress bar; one checkpoint at the end)."""
    return [
        f"env.num_agents={num_agents}", f"env.num_envs={num_envs}", f"train.num_iterations={iterations}",
        "train.eval_every=0", "train.plots=false", "train.tensorboard=false", "train.progress=false",
        f"train.checkpoint_every={iterations}", f"train.num_threads={threads}",
    ]


def measure(num_agents: int, num_envs: int, iterations: int, threads: int, extra: list[str]) -> dict[str, float]:
    overrides = extra + timing_overrides(num_agents, num_envs, iterations, threads)
    config = ppo.make_config("rendezvous", overrides=overrides)
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = ppo.Trainer(config, run_dir, log=lambda _: None)
        trainer.run()
        rows = trainer.rows[1:] or trainer.rows  # drop the warm-up iteration
        first = trainer.rows[0]["rollout_s"] + trainer.rows[0]["update_s"]
    rollout = statistics.median(r["rollout_s"] for r in rows)
    update = statistics.median(r["update_s"] for r in rows)
    agent_steps = config.ppo.num_steps * num_envs * num_agents
    return {"rollout_s": rollout, "update_s": update, "agent_steps": agent_steps,
            "rollout_rate": agent_steps / rollout, "update_rate": agent_steps / update,
            "rate": agent_steps / (rollout + update),
            "warmup_extra_s": first - (rollout + update)}  # the first iteration's surplus: compiling


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, nargs="+", default=[10, 20, 100])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="extra config override, e.g. --set env.options.culling='\"knn\"' --set env.options.k=8")
    parser.add_argument("--compile", action="store_true", help="also time each N with policy.compile = true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"rendezvous preset, {args.envs} worlds x 24 steps per iteration, {args.threads} thread(s), "
          f"median of {max(args.iterations - 1, 1)} iterations" + (f", {' '.join(args.overrides)}" if args.overrides else ""))
    modes = {"eager": []} | ({"compiled": ["policy.compile=true"]} if args.compile else {})
    print(f"| {'N':>4} | {'policy':>8} | {'agent-steps/it':>14} | {'rollout s':>9} | {'update s':>8} "
          f"| {'rollout agent-steps/s':>21} | {'update agent-steps/s':>20} | {'iteration agent-steps/s':>23} "
          f"| {'1st iteration extra s':>21} |")
    print(f"|{'-' * 6}|{'-' * 10}|{'-' * 16}|{'-' * 11}|{'-' * 10}|{'-' * 23}|{'-' * 22}|{'-' * 25}|{'-' * 23}|")
    for n in args.agents:
        for mode, extra in modes.items():
            m = measure(n, args.envs, args.iterations, args.threads, args.overrides + extra)
            print(f"| {n:>4} | {mode:>8} | {m['agent_steps']:>14} | {m['rollout_s']:>9.3f} | {m['update_s']:>8.3f} | "
                  f"{m['rollout_rate']:>21,.0f} | {m['update_rate']:>20,.0f} | {m['rate']:>23,.0f} "
                  f"| {m['warmup_extra_s']:>21.1f} |")


if __name__ == "__main__":
    main()
