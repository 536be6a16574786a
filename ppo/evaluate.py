"""Evaluation of a trained policy (the protocol of docs/ppo.md, "Evaluation protocol"), and ``python -m ppo evaluate``.

Every evaluation (periodic during training, ``python -m ppo evaluate``, sweeps) has two parts, both
acting with the Gaussian mean unless ``deterministic=False``, with observations normalized by the
statistics saved with the model (never updated here):

- the **circle-start trajectory**: one world from the fixed ``circle`` start (thesis chapter 6). With
  the mean action it is one deterministic trajectory, so it is run once and reported as one
  trajectory (``circle_trajectories = 1``); its metrics keep their plain names (``mean_return``,
  ``final_mean_pairwise_distance``, ``solved_rate`` 0 or 1, ...);
- the **random-start set**: ``eval.episodes`` (default 64) episodes from random starts, run as
  parallel worlds and seeded by ``eval.seed`` alone, so that every run and every evaluation sees the
  same starts (independent of ``train.seed``; no training generator is touched). Its metrics are
  prefixed ``random_``; the headline is the success rate ``random_<success_name>_rate`` with its Wilson
  score interval ``random_<success_name>_low`` / ``_high`` at ``eval.confidence`` (:mod:`ppo.statistics`).

Success is the env's hook ``env.episode_success(info)`` (swarm: rendezvous ``"solved"``, a final mean
pairwise distance <= 0.02 W; pursuit ``"capture"``, a catch within the episode); tasks without one
(dispersion) report no success columns.

Metrics of :func:`run_episodes` (one episode in each of the env's worlds):

- ``mean_return``: the episode's summed (unscaled) reward, averaged over episodes;
- ``final_reward``: the reward of the last step;
- ``final_<metric>`` for every per-world metric the env reports in ``info`` at the last step,
  e.g. ``final_mean_pairwise_distance`` (units of W) or ``final_caught`` (single-evader pursuit);
- ``mean_episode_length``: steps per episode, averaged over episodes (``episode_length`` is the
  longest); ``terminated_rate``: the fraction of episodes that ended by ``terminated`` (task success:
  a catch in single-evader pursuit) rather than by the step limit;
- envs whose ``env.episode_success(info)`` is not None: ``success_name`` and ``<success_name>_rate``,
  the fraction of episodes that count as a success at their end, and ``mean_<success_name>_time``,
  the first step (1-based) at which that held, averaged over those episodes (NaN when there are none):
  ``capture_rate`` / ``mean_capture_time`` for pursuit (the step of the first catch, the episode length
  for single-evader pursuit), ``solved_rate`` / ``mean_solved_time`` for rendezvous.

:func:`run_episodes` takes any action function (scripted baselines such as ``swarm.random_policy`` /
``swarm.chase_policy``: ``bench/eval_pursuit_baselines.py``); :func:`policy_action_fn` is the trained
policy as such a function; :func:`protocol_metrics` joins the two parts. Pictures of an episode are
drawn by ``swarm.render_episode`` (:meth:`ppo.train.Trainer.render_episode`).
"""

from __future__ import annotations

from typing import Any, Callable

import torch
from torch import Tensor

from .algorithm import GraphStore
from .normalization import GraphNormalizer
from .policy import GNNActorCritic
from .statistics import wilson_interval

__all__ = [
    "combine_episode_results",
    "evaluate_policy",
    "info_metrics",
    "policy_action_fn",
    "protocol_metrics",
    "run_episodes",
    "world_batches",
]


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


def policy_action_fn(
    policy: GNNActorCritic,
    normalizer: GraphNormalizer,
    deterministic: bool = True,
    seed: int = 0,
    max_batch_agents: int = 0,
) -> Callable[[Any, Any], Tensor]:
    """``act(obs, env) -> actions [B, N, 2]`` of a trained policy: the Gaussian mean (or a sample with a
    generator seeded by ``seed`` when ``deterministic=False``) of the observations normalized with the
    saved statistics (never updated). The shape of a ``swarm.Policy``, so it also drives
    ``swarm.rollout`` / ``swarm.render_episode``. The generator lives on the policy's device (so sampled
    evaluations on CUDA differ from those on the CPU; deterministic ones agree up to float rounding).
    ``max_batch_agents > 0``: the GNN runs on chunks of whole worlds of at most that many agents (at least
    one world), so its memory does not grow with the number of worlds; each world's actions are the same."""
    device = policy.log_std.device
    generator = torch.Generator(device=device).manual_seed(seed)

    def action_mean(obs: Any, env: Any) -> Tensor:
        worlds = max(1, max_batch_agents // env.num_agents)
        if max_batch_agents <= 0 or worlds >= env.num_envs:
            return policy.action_mean(normalizer.normalize(obs, update=False))
        store = GraphStore([obs])
        ids = torch.arange(env.num_envs, device=device)
        means = [
            policy.action_mean(normalizer.normalize(store.select(ids[i : i + worlds]), update=False))
            for i in range(0, env.num_envs, worlds)
        ]
        return torch.cat(means)

    @torch.no_grad()
    def act(obs: Any, env: Any) -> Tensor:
        mean = action_mean(obs, env)
        if not deterministic:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=device)
            mean = mean + torch.exp(policy.log_std) * noise
        return mean.reshape(env.num_envs, env.num_agents, env.action_size)

    return act


def evaluate_policy(
    policy: GNNActorCritic,
    normalizer: GraphNormalizer,
    env: Any,
    start: str = "circle",
    deterministic: bool = True,
    seed: int = 0,
    max_batch_agents: int = 0,
) -> dict[str, Any]:
    """One episode in each of the env's worlds with :func:`policy_action_fn`; returns the metrics."""
    act = policy_action_fn(
        policy, normalizer, deterministic=deterministic, seed=seed, max_batch_agents=max_batch_agents
    )
    result = run_episodes(act, env, start=start, seed=seed)
    result["deterministic"] = deterministic
    return result


@torch.no_grad()
def run_episodes(
    act: Callable[[Any, Any], Tensor],
    env: Any,
    start: str = "circle",
    seed: int = 0,
) -> dict[str, Any]:
    """One episode in each of the env's worlds with ``actions = act(obs, env)`` ``[B, N, 2]``; the metrics
    of :func:`evaluate_policy` (see the module docstring), without ``deterministic``."""
    B, N = env.num_envs, env.num_agents
    obs = env.reset(seed=seed, start=start)
    device = obs.device  # the env's device: every accumulator lives next to its rewards and flags
    returns = torch.zeros(B, dtype=torch.float64, device=device)
    finished = torch.zeros(B, dtype=torch.bool, device=device)
    final_reward = torch.zeros(B, dtype=torch.float64, device=device)
    lengths = torch.zeros(B, dtype=torch.float64, device=device)
    ended_by_termination = torch.zeros(B, dtype=torch.bool, device=device)
    first_success = torch.full((B,), float("nan"), dtype=torch.float64, device=device)
    succeeded = torch.zeros(B, dtype=torch.bool, device=device)
    episode_success = getattr(env, "episode_success", None)  # optional in the env contract (docs/CONTRACTS.md)
    success_name = getattr(env, "success_name", None) if callable(episode_success) else None
    final_metrics: dict[str, Tensor] = {}
    steps = 0
    while not bool(finished.all()):
        action = act(obs, env)
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        active = ~finished
        reward = reward.detach().to(torch.float64)
        returns = torch.where(active, returns + reward, returns)
        done = (terminated | truncated) & active
        final_reward = torch.where(done, reward, final_reward)
        lengths = torch.where(done, torch.full_like(lengths, float(steps)), lengths)
        ended_by_termination |= terminated & done
        if success_name is not None and episode_success is not None:
            success = episode_success(info).detach()
            new_success = active & success & torch.isnan(first_success)
            first_success = torch.where(new_success, torch.full_like(first_success, float(steps)), first_success)
            succeeded = torch.where(done, success, succeeded)
        for key, value in info_metrics(info, B).items():
            previous = final_metrics.get(key, torch.zeros(B, dtype=torch.float64, device=device))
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
    if success_name is not None:
        times = first_success[succeeded]
        result["success_name"] = success_name
        result[f"{success_name}_rate"] = float(succeeded.double().mean())
        result[f"mean_{success_name}_time"] = float(times.mean()) if bool(succeeded.any()) else float("nan")
    for key, value in final_metrics.items():
        result[f"final_{key}"] = float(value.mean())
    return result


def world_batches(episodes: int, num_agents: int, max_batch_agents: int) -> list[int]:
    """The env batches (worlds each) that run ``episodes`` worlds of ``num_agents`` agents with at most
    ``max_batch_agents`` agents stepped at once (whole worlds, at least one per batch; 0: one batch)."""
    per_batch = episodes if max_batch_agents == 0 else max(1, min(episodes, max_batch_agents // num_agents))
    full, rest = divmod(episodes, per_batch)
    return [per_batch] * full + ([rest] if rest else [])


def combine_episode_results(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The :func:`run_episodes` / :func:`evaluate_policy` results of several env batches as one set of
    episodes: per-episode means weighted by the batches' episodes, the mean time to success by their
    successes, ``episode_length`` (the longest) the maximum."""
    if len(parts) == 1:
        return dict(parts[0])
    episodes = [p["episodes"] for p in parts]
    total = sum(episodes)
    name = parts[0].get("success_name")
    success_time = f"mean_{name}_time" if name is not None else None
    out: dict[str, Any] = {}
    for key, first in parts[0].items():
        if key == "episodes":
            out[key] = total
        elif key == "episode_length":
            out[key] = max(p[key] for p in parts)
        elif key == success_time:
            successes = [p[f"{name}_rate"] * n for p, n in zip(parts, episodes)]
            timed = [(p[key], k) for p, k in zip(parts, successes) if k > 0]
            out[key] = sum(t * k for t, k in timed) / sum(k for _, k in timed) if timed else float("nan")
        elif isinstance(first, float):
            out[key] = sum(p[key] * n for p, n in zip(parts, episodes)) / total
        else:  # num_agents, start, deterministic, success_name: the same in every batch
            out[key] = first
    return out


def protocol_metrics(circle: dict[str, Any], random: dict[str, Any], confidence: float) -> dict[str, Any]:
    """One evaluation of the protocol (module docstring) from the :func:`run_episodes` results of the
    circle-start trajectory (one world) and of the random-start set.

    The trajectory's metrics keep their names, the set's are prefixed ``random_``; with a success
    rule, ``random_<success_name>_low`` / ``_high`` are the Wilson score interval of the set's success
    rate at ``confidence`` (the number of successes is ``rate * episodes``, exact in floating point).
    """
    if circle.get("episodes") != 1:
        raise ValueError(f"protocol_metrics: the circle start is one trajectory, got {circle.get('episodes')} worlds")
    out: dict[str, Any] = {"num_agents": circle["num_agents"], "circle_trajectories": 1}
    out.update({k: v for k, v in circle.items() if k not in ("episodes", "num_agents", "start")})
    out["random_episodes"] = random["episodes"]
    for key, value in random.items():
        if key not in ("episodes", "num_agents", "start", "deterministic", "success_name"):
            out[f"random_{key}"] = value
    name = random.get("success_name")
    if name is not None:
        successes = round(random[f"{name}_rate"] * random["episodes"])
        low, high = wilson_interval(successes, random["episodes"], confidence)
        out[f"random_{name}_low"], out[f"random_{name}_high"] = low, high
        out["confidence"] = confidence
        out["success_interval"] = "wilson"
    return out
