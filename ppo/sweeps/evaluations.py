"""Cached evaluations of finished runs on other agent counts (thesis section 6.2).

Each is the evaluation protocol (:meth:`ppo.Trainer.evaluate`: the circle-start trajectory and ``K``
random starts seeded by the run's ``eval.seed``). One JSON per run and setting
(``RUN/sweep-eval-n<M>-<K>ep.json``, :func:`ppo.sweeps.layout.eval_path`)
records the checkpoint iteration it was computed at, so a rerun only evaluates what is new or a run
whose checkpoint changed.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

from ..checkpoint import atomic_write_json, read_json
from ..config import EvalConfig
from ..train import load_run
from .layout import RunInfo, eval_path, find_runs, read_run_config

__all__ = ["cached_evaluation", "evaluate_cached", "evaluate_sweep", "run_eval_episodes"]


def evaluate_cached(trainer: Any, run_dir: str, num_agents: int, episodes: Optional[int] = None) -> dict:
    """``trainer.evaluate`` on ``num_agents`` agents, cached in the run directory by checkpoint iteration."""
    episodes = episodes or trainer.config.eval.episodes
    path = eval_path(run_dir, num_agents, episodes)
    cached = read_json(path)
    if isinstance(cached, dict) and cached.get("checkpoint_iteration") == trainer.iteration:
        return cached
    result = trainer.evaluate(num_agents=num_agents, episodes=episodes)
    result = {k: v for k, v in result.items() if isinstance(v, (bool, int, float, str))}
    result["checkpoint_iteration"] = trainer.iteration
    atomic_write_json(path, result)
    return result


def run_eval_episodes(run: RunInfo) -> int:
    """The run's ``eval.episodes`` (from its config.toml; ppo's default without one)."""
    ev = read_run_config(run.run_dir).get("eval", {})
    return int(ev.get("episodes", EvalConfig().episodes))


def cached_evaluation(run: RunInfo, num_agents: int, episodes: Optional[int] = None) -> Optional[dict]:
    """The cached evaluation of a finished run at its final checkpoint, else None."""
    cached = read_json(eval_path(run.run_dir, num_agents, episodes or run_eval_episodes(run)))
    if not isinstance(cached, dict) or run.done is None:
        return None
    return cached if cached.get("checkpoint_iteration") == run.done.get("iteration") else None


def evaluate_sweep(
    sweep_dir: str,
    agents: Sequence[int],
    episodes: Optional[int] = None,
    progress: bool = True,
) -> dict[str, int]:
    """Evaluate every finished run on each agent count (cached); returns counts computed/cached/unfinished."""
    counts = {"computed": 0, "cached": 0, "unfinished": 0}
    runs = find_runs(sweep_dir)
    bar = None
    if progress:
        from tqdm import tqdm  # optional until a bar is drawn

        bar = tqdm(total=len(runs), desc="evaluate", unit="run", dynamic_ncols=True)
    try:
        for run in runs:
            if run.done is None:
                counts["unfinished"] += 1
            else:
                trainer = None
                for m in agents:
                    if cached_evaluation(run, m, episodes) is not None:
                        counts["cached"] += 1
                        continue
                    if trainer is None:
                        trainer = load_run(run.run_dir)
                        trainer.log = lambda text: None
                    evaluate_cached(trainer, run.run_dir, m, episodes)
                    counts["computed"] += 1
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return counts
