"""Evaluation episodes of a trained policy, and ``python -m ppo evaluate RUN``.

Evaluation runs ``episodes`` worlds in parallel for one episode each, from the ``circle`` start
(fixed, comparable between runs: thesis chapter 6) or ``random`` starts, acting with the
Gaussian mean unless ``deterministic=False``. Observations are normalized with the statistics
saved with the model (never updated here). Metrics:

- ``mean_return``: the episode's summed (unscaled) reward, averaged over episodes;
- ``final_reward``: the reward of the last step;
- ``final_<metric>`` for every per-world metric the env reports in ``info`` at the last step,
  e.g. ``final_mean_pairwise_distance`` (units of W; rendezvous "solved" at <= 0.02) or
  ``final_caught`` (single-evader pursuit: the capture rate);
- ``mean_episode_length``: steps per episode, averaged over episodes (``episode_length`` is the
  longest); ``terminated_rate``: the fraction of episodes that ended by ``terminated`` (task success:
  a catch in single-evader pursuit) rather than by the step limit;
- pursuit (envs whose ``info`` has ``episode_catches``): ``capture_rate``, the fraction of episodes
  with a catch before the step limit, and ``mean_capture_time``, the step of the first catch
  (1-based: the episode length for single-evader pursuit) averaged over the episodes with a catch
  (NaN when none was caught).

:func:`evaluate_actions` runs the same episodes for any action function (scripted baselines such as
``swarm.render.random_policy`` / ``chase_policy``: ``bench/eval_pursuit_baselines.py``).
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Union

import numpy as np
import torch
from torch import Tensor

from graphblocks import GraphsTuple, HeteroGraphsTuple

from .normalization import GraphNormalizer
from .policy import GNNActorCritic

__all__ = ["evaluate_actions", "evaluate_policy", "info_metrics", "env_positions"]

AnyGraph = Union[GraphsTuple, HeteroGraphsTuple]


def info_metrics(info: dict, num_envs: int) -> dict[str, Tensor]:
    """The per-world ``[B]`` task metrics in an env ``info`` dict.

    Left out: ``final_obs``/``final_mask`` and the env's own ``episode_return``/``episode_length``
    (the trainer and the evaluation track returns themselves).
    """
    out = {}
    for key, value in info.items():
        if key in ("final_obs", "final_mask", "episode_return", "episode_length"):
            continue
        if isinstance(value, Tensor) and value.dim() == 1 and value.shape[0] == num_envs:
            out[key] = value.detach().to(torch.float64)
    return out


def env_positions(env: Any) -> Optional[np.ndarray]:
    """Agent positions ``[B, N, 2]`` (and ``None`` where the env does not expose them)."""
    for name in ("positions", "agent_positions", "pos"):
        value = getattr(env, name, None)
        if callable(value):
            value = value()
        if isinstance(value, Tensor) and value.dim() == 3 and value.shape[-1] == 2:
            return value.detach().cpu().numpy().copy()
    return None


def _positions_after(env: Any, before: np.ndarray, action: Tensor, info: dict) -> Optional[np.ndarray]:
    """Positions at the end of the last step, before the autoreset replaced them (for plots).

    Uses ``info["final_positions"]`` where the env gives it, else replays the direct dynamics
    ``p + max_speed * clip(a, -1, 1)`` (wrapped on a torus, clipped in a bordered world).
    """
    final = info.get("final_positions")
    if isinstance(final, Tensor):
        return final.detach().cpu().numpy().copy()
    speed, W = getattr(env, "max_speed", None), getattr(env, "world_size", None)
    if speed is None or W is None:
        return None
    p = before + float(speed) * np.clip(action.detach().cpu().numpy(), -1.0, 1.0)
    return np.mod(p, W) if getattr(env, "torus", True) else np.clip(p, 0.0, W)


@torch.no_grad()
def evaluate_policy(
    policy: GNNActorCritic,
    normalizer: GraphNormalizer,
    env: Any,
    start: str = "circle",
    deterministic: bool = True,
    seed: int = 0,
    record: bool = False,
) -> dict[str, Any]:
    """One episode in each of the env's worlds; returns the metrics (and ``trajectory`` if ``record``).

    ``trajectory`` is ``[steps + 1, B, N, 2]`` agent positions when the env exposes them.
    """
    B, N, D = env.num_envs, env.num_agents, env.action_size
    generator = torch.Generator().manual_seed(seed)

    def act(obs: Any, env: Any) -> Tensor:
        graph = normalizer.normalize(obs, update=False)
        mean = policy.action_mean(graph)
        if deterministic:
            action = mean
        else:
            action = mean + torch.exp(policy.log_std) * torch.randn(mean.shape, generator=generator)
        return action.reshape(B, N, D)

    result = evaluate_actions(act, env, start=start, seed=seed, record=record)
    result["deterministic"] = deterministic
    return result


@torch.no_grad()
def evaluate_actions(
    act: Callable[[Any, Any], Tensor],
    env: Any,
    start: str = "circle",
    seed: int = 0,
    record: bool = False,
) -> dict[str, Any]:
    """One episode in each of the env's worlds with ``actions = act(obs, env)`` ``[B, N, 2]``; the metrics
    of :func:`evaluate_policy` (see the module docstring), without ``deterministic``."""
    B, N = env.num_envs, env.num_agents
    obs = env.reset(seed=seed, start=start)
    returns = torch.zeros(B, dtype=torch.float64)
    finished = torch.zeros(B, dtype=torch.bool)
    final_reward = torch.zeros(B, dtype=torch.float64)
    lengths = torch.zeros(B, dtype=torch.float64)
    ended_by_termination = torch.zeros(B, dtype=torch.bool)
    first_catch = torch.full((B,), float("nan"), dtype=torch.float64)
    has_catches = False
    final_metrics: dict[str, Tensor] = {}
    trajectory = []
    steps = 0
    while not bool(finished.all()):
        action = act(obs, env)
        before = env_positions(env) if record else None
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        if before is not None:
            trajectory.append(before)
            if bool((terminated | truncated | finished).all()):  # every episode is over: add the end points
                after = _positions_after(env, before, action, info)
                if after is not None:
                    trajectory.append(after)
        active = ~finished
        reward = reward.detach().to(torch.float64)
        returns = torch.where(active, returns + reward, returns)
        done = (terminated | truncated) & active
        final_reward = torch.where(done, reward, final_reward)
        lengths = torch.where(done, torch.full_like(lengths, float(steps)), lengths)
        ended_by_termination |= terminated & done
        catches = info.get("episode_catches")
        if isinstance(catches, Tensor):
            has_catches = True
            new_catch = active & (catches.detach().cpu() > 0) & torch.isnan(first_catch)
            first_catch = torch.where(new_catch, torch.full_like(first_catch, float(steps)), first_catch)
        for key, value in info_metrics(info, B).items():
            previous = final_metrics.get(key, torch.zeros(B, dtype=torch.float64))
            final_metrics[key] = torch.where(done, value, previous)
        finished |= done
        if steps > 100_000:
            raise RuntimeError("evaluation: an episode did not end within 100000 steps")
    result: dict[str, Any] = {
        "episodes": B,
        "num_agents": N,
        "start": start,
        "episode_length": steps,
        "mean_episode_length": float(lengths.mean()),
        "terminated_rate": float(ended_by_termination.double().mean()),
        "mean_return": float(returns.mean()),
        "final_reward": float(final_reward.mean()),
    }
    if has_catches:
        caught = ~torch.isnan(first_catch)
        result["capture_rate"] = float(caught.double().mean())
        result["mean_capture_time"] = float(first_catch[caught].mean()) if bool(caught.any()) else float("nan")
    for key, value in final_metrics.items():
        result[f"final_{key}"] = float(value.mean())
    if record:
        result["trajectory"] = np.stack(trajectory) if len(trajectory) > 1 else None
        result["world_size"] = float(getattr(env, "world_size", 1.0))
    return result
