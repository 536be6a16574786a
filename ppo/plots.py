"""PNG learning curves of a run (matplotlib, Agg backend); episode pictures are ``swarm.render_episode``."""

from __future__ import annotations

import os
from typing import Any, Sequence

__all__ = ["plot_learning_curve", "pyplot", "save_figure"]


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str) -> None:
    """Save ``fig`` as a PNG at ``path`` atomically (a temporary file, then ``os.replace``)."""
    tmp = f"{path}.tmp{os.getpid()}.png"
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    os.replace(tmp, path)


#: The colour of each curve, the same in every panel.
_COLORS = {"training (sampled)": "C0", "circle-start trajectory": "C1", "random starts": "C2"}


def plot_learning_curve(rows: Sequence[dict[str, Any]], path: str) -> None:
    """Episode return and final-step reward (training), the success rates of the evaluation protocol
    (the circle-start trajectory's 0/1 and the random-start rate with its interval band), the pursuit
    capture rate and time, and every ``eval_final_*`` metric; evaluation curves of the circle-start
    trajectory and of the random-start set (``eval_random_*``) side by side."""
    plt = pyplot()
    extra = [k for k in ("eval_mean_capture_time",) if any(k in r for r in rows)]
    eval_keys = extra + sorted({k for r in rows for k in r if k.startswith("eval_final_") and k != "eval_final_reward"})
    # the success rule's name (rendezvous "solved", pursuit "capture"): the column with a Wilson interval
    lows = sorted({k for r in rows for k in r if k.startswith("eval_random_") and k.endswith("_low")})
    name = lows[0][len("eval_random_") : -len("_low")] if lows else None
    success = name is not None
    panels = 2 + int(success) + len(eval_keys)
    cols = min(panels, 3)
    rows_ = -(-panels // cols)
    fig, grid = plt.subplots(rows_, cols, figsize=(4.2 * cols, 3.4 * rows_), squeeze=False)
    axes = list(grid.flat)[:panels]
    for ax in list(grid.flat)[panels:]:
        ax.set_visible(False)

    def curve(ax: Any, key: str, label: str) -> None:
        xs = [r["agent_steps"] for r in rows if key in r]
        ys = [r[key] for r in rows if key in r]
        if xs:
            ax.plot(xs, ys, label=label, color=_COLORS[label], marker="." if len(xs) < 30 else None)

    def evaluation(ax: Any, key: str) -> None:
        curve(ax, key, "circle-start trajectory")
        curve(ax, "eval_random_" + key[len("eval_") :], "random starts")

    curve(axes[0], "episode_return", "training (sampled)")
    evaluation(axes[0], "eval_mean_return")
    axes[0].set_title("episode return")
    curve(axes[1], "episode_final_reward", "training (sampled)")
    evaluation(axes[1], "eval_final_reward")
    axes[1].set_title("final-step reward")
    if success:
        ax = axes[2]
        curve(ax, f"eval_{name}_rate", "circle-start trajectory")
        curve(ax, f"eval_random_{name}_rate", "random starts")
        band = [r for r in rows if f"eval_random_{name}_low" in r]
        ax.fill_between(
            [r["agent_steps"] for r in band],
            [r[f"eval_random_{name}_low"] for r in band],
            [r[f"eval_random_{name}_high"] for r in band],
            color=_COLORS["random starts"],
            alpha=0.2,
            lw=0,
        )
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(f"{name} rate (random starts: Wilson interval)")
    for ax, key in zip(axes[2 + int(success) :], eval_keys):
        evaluation(ax, key)
        if key.startswith("eval_final_"):
            curve(ax, "episode_" + key[len("eval_final_") :], "training (sampled)")
        ax.set_title(key[len("eval_") :].replace("_", " "))
    for ax in axes:
        ax.set_xlabel("agent steps")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
