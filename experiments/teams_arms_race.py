"""Adversarial pursuit arms race: learned pursuers against a learned evader, trained together (docs/ppo.md, "Teams").

Trains ``experiments/configs/pursuit-teams.toml`` (on top of the pursuit preset) and keeps every checkpoint
(``OUT/snapshots/iter_XXXX/checkpoint.pt``). Every checkpoint is evaluated with the protocol's 64 random starts
(seeded by ``eval.seed``, Wilson 95 % intervals): the learned pursuers against the co-trained learned evader
and against the scripted voronoi evader (the run's own periodic evaluation, ``eval_*`` and
``eval_evaders_scripted_*``), and each checkpoint's evader against the scripted chase pursuers (its strength
against a fixed opponent). Then a cross-play matrix: the pursuers of checkpoint i against the evader of
checkpoint j (``ppo.teams``, the same protocol). Writes a per-checkpoint CSV, the cross-play CSV and a PNG::

    python experiments/teams_arms_race.py --out /work/runs/arms --figure docs/figures/ppo_teams_arms_race.png \\
        --csv docs/figures/ppo_teams_arms_race.csv [--set KEY=VALUE ...]

Rerunning on the same ``--out`` resumes the training (and redoes the evaluations, which are cheap).
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import sys
from typing import Any

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import torch  # noqa: E402

import swarm  # noqa: E402
from ppo.config import make_config  # noqa: E402
from ppo.plots import pyplot, save_figure  # noqa: E402
from ppo.teams import TeamTrainer, members_of, team_action_fn  # noqa: E402
from ppo.train import CHECKPOINT, load_run  # noqa: E402

CONFIG = os.path.join(ROOT, "experiments", "configs", "pursuit-teams.toml")


class SnapshotTrainer(TeamTrainer):
    """A team trainer that keeps a copy of every checkpoint it writes (``snapshots/iter_XXXX``)."""

    def save(self) -> None:
        super().save()
        snap = os.path.join(self.run_dir, "snapshots", f"iter_{self.iteration:04d}")
        os.makedirs(snap, exist_ok=True)
        shutil.copyfile(self.path(CHECKPOINT), os.path.join(snap, CHECKPOINT))


def _rate(row: dict[str, Any], prefix: str) -> tuple[float, float, float]:
    return tuple(float(row[f"eval_{prefix}random_capture_{k}"]) for k in ("rate", "low", "high"))  # type: ignore[return-value]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="run directory (resumed when it has a checkpoint)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--figure", help="PNG path")
    p.add_argument("--csv", help="per-checkpoint CSV path (the cross-play CSV goes next to it, *_crossplay.csv)")
    p.add_argument("--crossplay", type=int, default=5, help="checkpoints in the cross-play matrix (evenly spaced)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    config = make_config("pursuit", CONFIG, args.overrides)
    trainer = SnapshotTrainer(config, args.out)
    trainer.run()
    rows = [r for r in trainer.rows if "eval_random_capture_rate" in r]

    # the per-checkpoint table: the run's own evaluations at its checkpoints
    table = []
    for r in rows:
        learned, scripted = _rate(r, ""), _rate(r, "evaders_scripted_")
        table.append(
            {
                "iteration": r["iteration"],
                "agent_steps": r["agent_steps"],
                "vs_learned_capture_rate": learned[0],
                "vs_learned_low": learned[1],
                "vs_learned_high": learned[2],
                "vs_scripted_capture_rate": scripted[0],
                "vs_scripted_low": scripted[1],
                "vs_scripted_high": scripted[2],
                "vs_learned_circle_capture": r["eval_capture_rate"],
                "vs_scripted_circle_capture": r["eval_evaders_scripted_capture_rate"],
                "vs_learned_mean_capture_time": r.get("eval_random_mean_capture_time", float("nan")),
                "evaders_episode_return": r.get("evaders_episode_return", float("nan")),
            }
        )

    # the evader's strength against a fixed opponent: the scripted chase pursuers against each snapshot's evader
    snaps_dir = os.path.join(args.out, "snapshots")
    snaps = sorted(os.listdir(snaps_dir))
    chase = swarm.chase_policy()
    by_iteration = {t["iteration"]: t for t in table}
    for s in snaps:
        run = load_run(os.path.join(snaps_dir, s))
        evader = next(m for m in members_of(run) if m.node_type == "evader")

        def chase_vs(seed: int, evader: Any = evader) -> Any:
            learned = team_action_fn([evader], True, seed)
            return lambda obs, env: {"agent": chase(obs, env), **learned(obs, env)}

        result = run.run_protocol(chase_vs)
        row = by_iteration.get(run.iteration)
        if row is not None:
            row.update(
                {
                    "chase_vs_learned_capture_rate": result["random_capture_rate"],
                    "chase_vs_learned_low": result["random_capture_low"],
                    "chase_vs_learned_high": result["random_capture_high"],
                }
            )

    # cross-play: pursuers of snapshot i against the evader of snapshot j
    k = min(args.crossplay, len(snaps))
    picked = [snaps[round(i * (len(snaps) - 1) / max(1, k - 1))] for i in range(k)]
    loaded = {s: load_run(os.path.join(snaps_dir, s)) for s in picked}
    members = {s: {m.node_type: m for m in members_of(t)} for s, t in loaded.items()}
    cross = []
    for ps in picked:
        for es in picked:
            team = [members[ps]["agent"], members[es]["evader"]]
            base = loaded[ps]
            result = base.run_protocol(lambda seed, team=team: team_action_fn(team, True, seed))
            cross.append(
                {
                    "pursuers_iteration": loaded[ps].iteration,
                    "evader_iteration": loaded[es].iteration,
                    "random_capture_rate": result["random_capture_rate"],
                    "random_capture_low": result["random_capture_low"],
                    "random_capture_high": result["random_capture_high"],
                }
            )
            print(f"pursuers {ps} vs evader {es}: random-start capture {result['random_capture_rate']:.3f}")

    if args.csv:
        for path, data in ((args.csv, table), (args.csv.replace(".csv", "_crossplay.csv"), cross)):
            with open(path, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for row in data for k in row)))
                w.writeheader()
                w.writerows(data)
    for t in table:
        print(
            f"iteration {t['iteration']:4d}: capture vs learned evader {t['vs_learned_capture_rate']:.3f} "
            f"[{t['vs_learned_low']:.3f}, {t['vs_learned_high']:.3f}], vs voronoi {t['vs_scripted_capture_rate']:.3f} "
            f"[{t['vs_scripted_low']:.3f}, {t['vs_scripted_high']:.3f}]"
        )
    if args.figure:
        plt = pyplot()
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.5, 3.8))
        x = [t["agent_steps"] / 1e6 for t in table]
        for key, label, color in (
            ("vs_learned", "learned pursuers vs co-trained learned evader", "C3"),
            ("vs_scripted", "learned pursuers vs scripted voronoi evader", "C0"),
            ("chase_vs_learned", "scripted chase pursuers vs learned evader", "C2"),
        ):
            if f"{key}_capture_rate" not in table[0]:
                continue
            ax.plot(x, [t[f"{key}_capture_rate"] for t in table], marker="o", color=color, label=label)
            ax.fill_between(
                x, [t[f"{key}_low"] for t in table], [t[f"{key}_high"] for t in table], color=color, alpha=0.15
            )
        ax.set_xlabel("agent-steps (M)")
        ax.set_ylabel(f"capture rate, {config.eval.episodes} random starts (95 % Wilson)")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title("arms race over training")
        ax.legend(fontsize=7, loc="best")
        its = sorted({c["pursuers_iteration"] for c in cross})
        grid = [
            [
                next(
                    c["random_capture_rate"]
                    for c in cross
                    if c["pursuers_iteration"] == i and c["evader_iteration"] == j
                )
                for j in its
            ]
            for i in its
        ]
        im = bx.imshow(grid, origin="lower", vmin=0, vmax=1, cmap="viridis")
        bx.set_xticks(range(len(its)), [str(i) for i in its])
        bx.set_yticks(range(len(its)), [str(i) for i in its])
        bx.set_xlabel("evader from iteration")
        bx.set_ylabel("pursuers from iteration")
        bx.set_title("cross-play capture rate")
        for a, row in enumerate(grid):
            for b, v in enumerate(row):
                bx.text(b, a, f"{v:.2f}", ha="center", va="center", fontsize=7, color="w" if v < 0.5 else "k")
        fig.colorbar(im, ax=bx, fraction=0.046)
        fig.tight_layout()
        save_figure(fig, args.figure)
        plt.close(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
