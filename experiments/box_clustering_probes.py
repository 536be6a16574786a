"""Box clustering diagnosis (docs/results.md, "Beyond the thesis: Box Clustering", "Diagnosis").

::

    python experiments/box_clustering_probes.py signal
    python experiments/box_clustering_probes.py capacity [--steps 400] [--set policy.latent_size=64 ...]
    python experiments/box_clustering_probes.py rollout RUN_DIR [RUN_DIR ...]
    python experiments/box_clustering_probes.py scripted

``signal``: on 64 random starts of the env defaults (10 agents, 6 boxes, C = 2, W = 12), the fraction of
agent-steps inside a box and of box-steps in which a box moves, under uniform actions, Gaussian noise of
std 0.37 (the preset's initial policy) and ``herd_policy``, over 99 steps (the 100th auto-resets); the
mean distance from an agent to its nearest box at the start; and the per-step change of the summed cluster
distance when one agent pushes a box straight toward / away from the rest of its cluster.

``capacity``: supervised check of the preset's actor (``--set`` overrides on top of the preset): regress
its action mean on the unit vector from each agent to its nearest box (the first thing a box-pushing
policy must do) for ``--steps`` Adam steps (lr 3e-3) on 32 worlds that move on with the target plus noise;
prints the mean squared error and cosine similarity every 100 steps.

``scripted``: myopic hand-written policies (every agent toward the mean offset of all boxes; toward the
mean position of its nearest box's cluster mates) against ``still`` and ``herd_policy`` on the same 64
random starts, from the documented starts and with ``near_box_start = 1`` (every agent inside a box).

``rollout``: each trained run's action mean (its latest checkpoint) and ``still`` (actions 0) on the same 64
random starts (seed 12345, 100 steps, the run's env options; a run trained with ``near_box_start`` also
on the documented starts without it): the mean distance from an agent to its nearest box and the summed
cluster distance (units of W) at steps 0 and 99, and the mean ``|a|``.
"""

from __future__ import annotations

import argparse
import tempfile
from typing import Any, Callable

import torch

import swarm
from ppo.config import make_config
from ppo.train import Trainer
from swarm.geometry import minimum_image, vector_norm


def _offsets(env: Any) -> torch.Tensor:
    """``[B, N, M, 2]`` box - agent (minimum image)."""
    return minimum_image(env.box_positions[:, None] - env.positions[:, :, None], env.world_size, env.torus)


def signal() -> None:
    g = torch.Generator().manual_seed(0)
    policies: dict[str, Callable[[Any, Any], torch.Tensor]] = {
        "uniform": lambda obs, env: torch.rand(64, 10, 2, generator=g) * 2 - 1,
        "noise 0.37": lambda obs, env: (torch.randn(64, 10, 2, generator=g) * 0.368).clamp(-1, 1),
        "herd": swarm.herd_policy(),
    }
    for name, policy in policies.items():
        env = swarm.make("box_clustering", num_envs=64, num_agents=10, max_steps=100, seed=0)
        obs = env.reset()
        if name == "uniform":
            start = vector_norm(_offsets(env)).amin(-1).mean()
            print(f"start: mean distance agent -> nearest box {start:.2f} (W = 12)")
        inside = moved = 0.0
        for _ in range(99):
            before = env.box_positions
            obs = env.step(policy(obs, env))[0]
            inside += (vector_norm(_offsets(env)) < env.box_radius).any(-1).float().mean().item()
            step = minimum_image(env.box_positions - before, env.world_size, env.torus)
            moved += (vector_norm(step) > 1e-9).float().mean().item()
        print(f"{name:>10}: agent-steps inside a box {inside / 99:.4f}, box-steps with a push {moved / 99:.4f}")
    for sign, label in ((1.0, "toward"), (-1.0, "away")):
        env = swarm.make("box_clustering", num_envs=64, num_agents=10, max_steps=100, seed=1)
        env.reset()
        others = [j for j in range(env.num_boxes) if env.box_clusters[j] == env.box_clusters[0] and j != 0]
        rel = minimum_image(env.box_positions[:, others] - env.box_positions[:, :1], env.world_size, env.torus).mean(1)
        u = rel / vector_norm(rel)[:, None]
        pos = env.positions.clone()
        pos[:, 0] = env.box_positions[:, 0] - sign * u * 0.9 * env.box_radius
        env.set_state(positions=pos)
        actions = torch.zeros(64, 10, 2)
        actions[:, 0] = sign * u
        d = [env.cluster_distances().sum(-1)]
        for _ in range(3):
            env.step(actions)
            d.append(env.cluster_distances().sum(-1))
        per_step = [round((d[i + 1] - d[i]).mean().item(), 4) for i in range(3)]
        print(f"one agent pushes box 0 {label} its cluster: cluster distance change per step {per_step} (units of W)")
    print(f"velocity penalty of that one agent at full speed: 0.1 * 1 / 10 agents = {0.1 / 10:.4f} per step")


def _toward_mates(env: Any) -> torch.Tensor:
    """``[B, N, 2]`` unit vectors from each agent toward the mean position of its nearest box's cluster mates."""
    off = _offsets(env)  # [B, N, M, 2]
    nearest = vector_norm(off).argmin(-1)  # [B, N]
    ids = torch.arange(env.num_boxes)
    mates = (env.box_clusters[nearest][..., None] == env.box_clusters) & (ids != nearest[..., None])  # [B, N, M]
    target = (off * mates[..., None]).sum(2) / mates.sum(-1, keepdim=True)
    return target / vector_norm(target)[..., None].clamp(min=1e-9)


def scripted() -> None:
    """Myopic hand-written policies vs still and herd on the 64 random starts of seed 12345 (100 steps)."""

    def toward_boxes(obs: Any, env: Any) -> torch.Tensor:
        mean = _offsets(env).mean(2)
        return mean / vector_norm(mean)[..., None].clamp(min=1e-9)

    policies: dict[str, Callable[[Any, Any], torch.Tensor]] = {
        "still": lambda obs, env: torch.zeros(64, 10, 2),
        "toward the mean box offset": toward_boxes,
        "toward the nearest box's cluster mates": lambda obs, env: _toward_mates(env),
        "herd": swarm.herd_policy(),
    }
    for near in (0.0, 1.0):
        for name, policy in policies.items():
            env = swarm.make("box_clustering", num_envs=64, num_agents=10, max_steps=100, near_box_start=near)
            obs = env.reset(seed=12345)
            for _ in range(99):
                obs = env.step(policy(obs, env))[0]
            d = env.cluster_distances().sum(-1).mean().item()
            print(f"near_box_start {near}: {name:>40}: cluster distance at step 99 {d:.4f} (W)")


def capacity(steps: int, overrides: list[str]) -> None:
    torch.manual_seed(0)
    config = make_config("box_clustering", overrides=["train.plots=false", *overrides])
    with tempfile.TemporaryDirectory() as out:
        policy = Trainer(config, out, log=lambda s: None).policy
    env = swarm.make("box_clustering", num_envs=32, num_agents=10, seed=5, **config.env.options)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    obs = env.reset()
    for it in range(steps):
        off = _offsets(env)
        nearest = torch.gather(off, 2, vector_norm(off).argmin(-1)[..., None, None].expand(-1, -1, 1, 2))[:, :, 0]
        y = (nearest / vector_norm(nearest)[..., None].clamp(min=1e-9)).reshape(-1, 2)
        m = policy.action_mean(obs)
        loss = ((m - y) ** 2).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if it % 100 == 0 or it == steps - 1:
            cos = torch.nn.functional.cosine_similarity(m, y, dim=-1).mean().item()
            print(f"step {it:4d}: mse {loss.item():.3f} cos {cos:.3f}", flush=True)
        with torch.no_grad():
            a = y.reshape(32, 10, 2) + 0.3 * torch.randn(32, 10, 2, generator=g)
        obs = env.step(a.clamp(-1, 1))[0]


def rollout(runs: list[str]) -> None:
    from ppo.evaluate import policy_action_fn
    from ppo.train import load_run

    def play(name: str, act: Callable[[Any, Any], torch.Tensor], options: dict[str, Any]) -> None:
        env = swarm.make("box_clustering", num_envs=64, num_agents=10, seed=12345, **options)
        obs = env.reset(seed=12345)
        near0, d0, speed = vector_norm(_offsets(env)).amin(-1).mean(), env.cluster_distances().sum(-1).mean(), 0.0
        with torch.no_grad():
            for _ in range(99):
                a = act(obs, env).reshape(64, 10, 2).clamp(-1, 1)
                speed += vector_norm(a).mean().item() / 99
                obs = env.step(a)[0]
        near, d = vector_norm(_offsets(env)).amin(-1).mean(), env.cluster_distances().sum(-1).mean()
        print(
            f"{name}: nearest box {near0:.2f} -> {near:.2f} (world units), "
            f"cluster distance {d0:.4f} -> {d:.4f} (W), mean |a| {speed:.3f}"
        )

    for run in runs:
        trainer = load_run(run)
        options = {k: v for k, v in trainer.config.env.options.items() if k != "device"}
        # the evaluation's action: the Gaussian mean of the observations normalized with the saved statistics
        act = policy_action_fn(trainer.policy, trainer.obs_normalizer)
        play(run, act, options)
        if options.get("near_box_start", 0) > 0:  # trained on easier starts: also on the documented ones
            standard = {k: v for k, v in options.items() if k != "near_box_start"}
            play(f"{run} (documented starts)", act, standard)
    play("still", lambda obs, env: torch.zeros(640, 2), {"max_steps": 100})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("probe", choices=("signal", "capacity", "rollout", "scripted"))
    p.add_argument("runs", nargs="*", help="rollout: run directories")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.probe == "signal":
        signal()
    elif args.probe == "rollout":
        rollout(args.runs)
    elif args.probe == "scripted":
        scripted()
    else:
        capacity(args.steps, args.overrides)


if __name__ == "__main__":
    main()
