"""Learning curve of ma_envs-faithful pursuit runs against Ruede et al. 2021's single-evader levels.

::

    python experiments/plot_pursuit_ma_envs.py RUN [RUN ...] --out docs/figures/pursuit_ma_envs_curve.png \\
        [--baselines BASELINES.json]

Plots, per run (``RUN/metrics.csv`` of ``python -m ppo train pursuit --config
experiments/configs/pursuit-ma-envs.toml``), the return per 1024-step episode against agent-steps: of the
training episodes that ended in an iteration (sampled actions) and of the periodic evaluations (mean
action: the 64 random starts of the evaluation protocol, ``eval_random_mean_return``; runs logged before
it: ``eval_mean_return``). Dashed lines: Ruede et al.'s reported medians, about -250 untrained and
-6.4 after about 20 M agent-steps (mean aggregation); dotted lines: the mean returns of the scripted
baselines in ``--baselines`` (a JSON of ``bench/eval_pursuit_baselines.py``).

``--csv PATH`` also writes every run's curve (one row per logged iteration: ``run``, ``iteration``,
``agent_steps`` and the plotted values); ``--table`` prints each run's final evaluation (the last row
with ``eval_random_mean_return``: return, capture rate with its Wilson interval, capture time) and their
interquartile mean with its 95 % stratified-bootstrap interval over the runs (``ppo.statistics``).

``--multi`` (runs of ``experiments/configs/pursuit-multi-ma-envs.toml``): catches per 1024-step episode
instead: of the training iterations (sampled actions; the mean reward per step, which counts catches,
times 1024, so every iteration gives a point although episodes end only every 16 iterations) and of the
evaluations (``eval_random_final_episode_catches``); dashed: Ruede et al.'s 0.3 untrained and 39.6 after
40 M agent-steps; dotted: the baselines' ``catches_per_episode``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ppo.plots import pyplot, save_figure  # noqa: E402
from ppo.statistics import aggregate_runs  # noqa: E402

RUEDE_UNTRAINED, RUEDE_TRAINED, RUEDE_AGENT_STEPS = -250.0, -6.4, 20e6
RUEDE_MULTI_UNTRAINED, RUEDE_MULTI_TRAINED, RUEDE_MULTI_AGENT_STEPS = 0.3, 39.6, 40e6


def read_curve(run: str, key: str) -> tuple[list[float], list[float]]:
    """``(agent_steps, values)`` of the rows of ``run/metrics.csv`` where ``key`` is set."""
    with open(Path(run) / "metrics.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get(key)]
    return [float(r["agent_steps"]) for r in rows], [float(r[key]) for r in rows]


CURVE_COLUMNS = (
    "episode_return",
    "mean_reward",
    "eval_random_mean_return",
    "eval_random_capture_rate",
    "eval_random_mean_capture_time",
    "eval_random_final_episode_catches",
)


def write_curves(runs: list[str], path: str) -> None:
    """One CSV row per logged iteration of every run: ``run, iteration, agent_steps`` and ``CURVE_COLUMNS``."""
    with open(path, "w", newline="") as out:
        writer = csv.writer(out)
        writer.writerow(["run", "iteration", "agent_steps", *CURVE_COLUMNS])
        for run in runs:
            with open(Path(run) / "metrics.csv", newline="") as f:
                for r in csv.DictReader(f):
                    writer.writerow(
                        [Path(run).name, r["iteration"], r["agent_steps"], *(r.get(k, "") for k in CURVE_COLUMNS)]
                    )


def print_final_table(runs: list[str]) -> None:
    """Markdown: each run's last random-start evaluation, then the IQM [95 % CI] over the runs."""
    finals = []
    for run in runs:
        with open(Path(run) / "metrics.csv", newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get("eval_random_mean_return")]
        if not rows:
            raise SystemExit(f"{run}: metrics.csv has no random-start evaluation (eval_random_mean_return)")
        finals.append((Path(run).name, rows[-1]))
    print("| run | agent-steps | return | capture rate [95 % CI] | mean capture time (steps) |")
    print("|---|---:|---:|---|---:|")
    for name, r in finals:
        rate, low, high = (
            100 * float(r[k])
            for k in ("eval_random_capture_rate", "eval_random_capture_low", "eval_random_capture_high")
        )
        steps = float(r["agent_steps"]) / 1e6
        time = float(r["eval_random_mean_capture_time"])
        ret = float(r["eval_random_mean_return"])
        print(f"| {name} | {steps:.1f} M | {ret:.1f} | {rate:.1f} % [{low:.1f}, {high:.1f}] | {time:.0f} |")
    for key, scale in (("eval_random_mean_return", 1.0), ("eval_random_capture_rate", 100.0)):
        agg = {k: scale * v for k, v in aggregate_runs([float(r[key]) for _, r in finals]).items()}
        print(f"- IQM of {key} over {len(finals)} runs: {agg['iqm']:.1f} [{agg['iqm_low']:.1f}, {agg['iqm_high']:.1f}]")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--baselines", help="JSON of bench/eval_pursuit_baselines.py: draw their mean returns")
    p.add_argument("--multi", action="store_true", help="multi-evader runs: catches per episode")
    p.add_argument("--csv", help="also write every run's curve to this CSV")
    p.add_argument("--table", action="store_true", help="print each run's final evaluation and their IQM")
    args = p.parse_args(argv)
    if args.csv:
        write_curves(args.runs, args.csv)
    if args.table:
        print_final_table(args.runs)
    if args.multi:
        return plot_multi(args)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for i, run in enumerate(args.runs):
        name = Path(run).name
        xs, ys = read_curve(run, "episode_return")
        ax.plot(xs, ys, color=f"C{i}", alpha=0.6, label=f"{name}: training episodes (sampled)")
        xs, ys = read_curve(run, "eval_random_mean_return")
        if not len(xs):  # a run logged before the evaluation protocol: its eval.start evaluation
            xs, ys = read_curve(run, "eval_mean_return")
        ax.plot(xs, ys, color=f"C{i}", marker="o", label=f"{name}: evaluation (mean action)")
    ax.axhline(RUEDE_UNTRAINED, color="k", ls="--", lw=1)
    ax.axhline(RUEDE_TRAINED, color="k", ls="--", lw=1)
    label_at = ax.get_yaxis_transform()  # x in axes fractions, y in data units
    ax.text(0.01, RUEDE_UNTRAINED + 3, "Ruede et al.: untrained", fontsize=8, transform=label_at)
    ax.text(
        0.01,
        RUEDE_TRAINED - 12,
        f"Ruede et al.: after {RUEDE_AGENT_STEPS / 1e6:.0f} M agent-steps",
        fontsize=8,
        transform=label_at,
    )
    if args.baselines:
        with open(args.baselines) as f:
            for k, row in enumerate(json.load(f)["results"]):
                ax.axhline(row["mean_return"], color=f"C{k + 5}", ls=":", lw=1.2)
                text = f"{row['policy']} (scripted)"
                ax.text(0.01, row["mean_return"] + 3, text, fontsize=8, color=f"C{k + 5}", transform=label_at)
    ax.set_xlabel("agent-steps")
    ax.set_ylabel("return per episode (1024 steps max)")
    ax.set_ylim(-260, 5)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    save_figure(fig, args.out)
    return 0


def plot_multi(args) -> int:
    """The ``--multi`` figure: catches per 1024-step episode against agent-steps."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for i, run in enumerate(args.runs):
        name = Path(run).name
        xs, ys = read_curve(run, "mean_reward")
        ax.plot(xs, [1024 * y for y in ys], color=f"C{i}", alpha=0.6, label=f"{name}: training (sampled)")
        xs, ys = read_curve(run, "eval_random_final_episode_catches")
        ax.plot(xs, ys, color=f"C{i}", marker="o", ls="none", label=f"{name}: evaluation (mean action)")
    label_at = ax.get_yaxis_transform()
    for level, text in (
        (RUEDE_MULTI_UNTRAINED, "Ruede et al.: untrained"),
        (RUEDE_MULTI_TRAINED, f"Ruede et al.: after {RUEDE_MULTI_AGENT_STEPS / 1e6:.0f} M agent-steps"),
    ):
        ax.axhline(level, color="k", ls="--", lw=1)
        ax.text(0.01, level + 0.6, text, fontsize=8, transform=label_at)
    if args.baselines:
        with open(args.baselines) as f:
            for k, row in enumerate(json.load(f)["results"]):
                ax.axhline(row["catches_per_episode"], color=f"C{k + 5}", ls=":", lw=1.2)
                text = f"{row['policy']} (scripted)"
                ax.text(0.4, row["catches_per_episode"] + 0.6, text, fontsize=8, color=f"C{k + 5}", transform=label_at)
    ax.set_xlabel("agent-steps")
    ax.set_ylabel("catches per 1024-step episode")
    ax.set_ylim(-1, 45)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center right")
    fig.tight_layout()
    save_figure(fig, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
