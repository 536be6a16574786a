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
- envs whose ``env.episode_success(info)`` is not None (pursuit: a catch; rendezvous: solved,
  final mean pairwise distance <= 0.02 W): ``<success_name>_rate``, the fraction of episodes that
  count as a success at their end, and ``mean_<success_name>_time``, the first step (1-based) at which
  that held, averaged over those episodes (NaN when there are none). ``env.success_name``:
  ``"capture"`` for pursuit (``capture_rate``, ``mean_capture_time``: the step of the first catch,
  the episode length for single-evader pursuit), ``"solved"`` for rendezvous.

:func:`evaluate_actions` runs the same episodes for any action function (scripted baselines such as
``swarm.random_policy`` / ``swarm.chase_policy``: ``bench/eval_pursuit_baselines.py``).
:func:`policy_action_fn` is the trained policy as such a function; pictures of its episodes are drawn
by ``swarm.render_episode`` (:meth:`ppo.train.Trainer.render_episode`).
"""

from __future__ import annotations

from typing import Any, Callable

import torch
from torch import Tensor

from .algorithm import GraphStore
from .normalization import GraphNormalizer
from .policy import GNNActorCritic

__all__ = ["evaluate_actions", "evaluate_policy", "info_metrics", "policy_action_fn"]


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
    result = evaluate_actions(act, env, start=start, seed=seed)
    result["deterministic"] = deterministic
    return result


@torch.no_grad()
def evaluate_actions(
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
        result[f"{success_name}_rate"] = float(succeeded.double().mean())
        result[f"mean_{success_name}_time"] = float(times.mean()) if bool(succeeded.any()) else float("nan")
    for key, value in final_metrics.items():
        result[f"final_{key}"] = float(value.mean())
    return result
