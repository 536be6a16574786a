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


def plot_learning_curve(rows: Sequence[dict[str, Any]], path: str) -> None:
    """Episode return and final-step reward (training), the pursuit capture rate and time, and every
    ``eval_final_*`` metric."""
    plt = pyplot()
    extra = [k for k in ("eval_capture_rate", "eval_mean_capture_time") if any(k in r for r in rows)]
    eval_keys = extra + sorted({k for r in rows for k in r if k.startswith("eval_final_") and k != "eval_final_reward"})
    panels = 2 + len(eval_keys)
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
            color = "C1" if label == "evaluation" else "C0"  # the same colour in every panel
            ax.plot(xs, ys, label=label, color=color, marker="." if len(xs) < 30 else None)

    curve(axes[0], "episode_return", "training (sampled)")
    curve(axes[0], "eval_mean_return", "evaluation")
    axes[0].set_title("episode return")
    curve(axes[1], "episode_final_reward", "training (sampled)")
    curve(axes[1], "eval_final_reward", "evaluation")
    axes[1].set_title("final-step reward")
    for ax, key in zip(axes[2:], eval_keys):
        curve(ax, key, "evaluation")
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
