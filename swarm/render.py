"""Pictures and animations of swarm episodes (matplotlib Agg, no display needed; pillow writes GIFs).

- :func:`rollout` runs one episode of world ``world`` of a batched env and records a :class:`Trajectory`
  (agent positions ``[T+1, N, 2]``, the task's body positions ``[T+1, M, 2]`` by type, rewards ``[T]``).
- :func:`render_episode` draws a trajectory as one picture (like the thesis figures 5.1-5.4): a line per
  agent (task bodies in red), open circles at the start, filled dots at the end (bodies: ``x`` at the
  start, a star at the end). On a torus, a path that leaves the world on one side continues on the
  other: each path is unwrapped (minimum-image steps) and drawn with the periodic copies that cross
  the world, clipped to the world square, so no line streaks across the picture.
- :func:`render_animation` writes an animated GIF, one frame per ``every`` steps (plus the last step).
- :func:`render_frame` draws the current state of an env as an RGB array (the adapters' ``render()``).

The task's non-agent bodies (``env.task_positions()``, pursuit: the evaders) are drawn in red, with a
circle of ``env.catch_radius`` around each where the task has one; a task with an optional
``task_body_groups() -> {node type: [M] int}`` (box clustering: each box's cluster) has its bodies
drawn in one colour per group. Policies
(``policy(obs, env) -> actions [B, N, 2]``) and the scripted baselines are in :mod:`swarm.baselines`.
Files are written atomically: to a temporary file next to the target, then ``os.replace``.
Matplotlib is imported on first use.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np
import torch

from .baselines import Policy, random_policy

__all__ = ["Trajectory", "animation_frames", "render_animation", "render_episode", "render_frame", "rollout"]


@dataclass
class Trajectory:
    """One recorded episode of one world.

    ``positions [T+1, N, 2]`` agent positions from the start to the end of the episode (world units);
    ``task_positions``: node type -> ``[T+1, M, 2]`` positions of the task's other bodies (pursuit:
    ``{"evader": ...}``; empty for rendezvous and dispersion); ``rewards [T]``; ``caught [T]`` bodies caught
    per step (tasks whose info has ``caught``) or ``None``; ``world_size``, ``torus``, ``task`` (env name),
    ``catch_radius`` (tasks with catches), ``terminated`` (the episode ended by the task, not by the step limit),
    ``body_groups``: node type -> ``[M]`` colour group of each body (box clustering: the box's cluster).
    """

    positions: np.ndarray
    rewards: np.ndarray
    world_size: float
    torus: bool
    task: str = "swarm"
    task_positions: dict[str, np.ndarray] = field(default_factory=dict)
    caught: Optional[np.ndarray] = None
    catch_radius: Optional[float] = None
    terminated: bool = False
    extra: dict = field(default_factory=dict)
    body_groups: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        """``T``, the number of steps."""
        return int(self.rewards.shape[0])

    @property
    def episode_return(self) -> float:
        return float(self.rewards.sum())


# ----------------------------------------------------------------------------- recording


def rollout(
    env: Any,
    policy_fn: Optional[Policy] = None,
    world: int = 0,
    start: str = "circle",
    seed: Optional[int] = None,
    max_steps: Optional[int] = None,
) -> Trajectory:
    """Run the batched ``env`` until world ``world``'s episode ends (or ``max_steps``); record that world.

    ``policy_fn(obs, env) -> actions [B, N, 2]`` (``None``: :func:`random_policy` with ``seed`` or 0).
    ``env.reset(seed=seed, start=start)`` starts the episode. The last recorded positions are the state
    the episode ended in (``info["final_positions"]``, before the env's autoreset).
    """
    if policy_fn is None:
        policy_fn = random_policy(0 if seed is None else seed)
    if not 0 <= world < env.num_envs:
        raise ValueError(f"world: expected an index in [0, {env.num_envs}), got {world}")
    limit = env.max_steps if max_steps is None else int(max_steps)
    obs = env.reset(seed=seed, start=start)
    pos = [env.positions[world].detach().cpu().numpy().copy()]
    bodies = {kind: [p[world].detach().cpu().numpy().copy()] for kind, p in env.task_positions().items()}
    rewards, caught = [], []
    terminated = False
    with torch.no_grad():
        for _ in range(limit):
            actions = policy_fn(obs, env)
            obs, reward, term, trunc, info = env.step(actions)
            rewards.append(float(reward[world]))
            if "caught" in info:
                caught.append(int(info["caught"][world]))
            ended = bool(term[world] | trunc[world])
            p = info["final_positions"] if ended else env.positions
            pos.append(p[world].detach().cpu().numpy().copy())
            now = env.task_positions()
            for kind, track in bodies.items():
                p = info[f"final_{kind}_positions"] if ended else now[kind]
                track.append(p[world].detach().cpu().numpy().copy())
            if ended:
                terminated = bool(term[world])
                break
    return Trajectory(
        positions=np.stack(pos),
        rewards=np.asarray(rewards, dtype=np.float64),
        world_size=float(env.world_size),
        torus=bool(env.torus),
        task=getattr(env, "name", "swarm"),
        task_positions={kind: np.stack(track) for kind, track in bodies.items()},
        caught=np.asarray(caught, dtype=np.int64) if caught else None,
        catch_radius=env.catch_radius,
        terminated=terminated,
        body_groups=_body_groups(env),
    )


def _as_trajectory(
    source: Union[Trajectory, Any], policy_fn: Optional[Policy], world: int, start: str, seed: Optional[int]
) -> Trajectory:
    if isinstance(source, Trajectory):
        return source
    if not hasattr(source, "step"):
        raise TypeError(f"expected a Trajectory or a swarm env, got {type(source).__name__}")
    return rollout(source, policy_fn, world=world, start=start, seed=seed)


# ----------------------------------------------------------------------------- drawing


def _figure(figsize: tuple[float, float], dpi: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _torus_copies(path: np.ndarray, W: float, torus: bool) -> list[np.ndarray]:
    """Polylines that draw ``path [T, 2]`` inside ``[0, W]^2`` (clipped by the axes) without wrap streaks."""
    if not torus or len(path) < 2:
        return [path]
    steps = np.diff(path, axis=0)
    steps -= W * np.round(steps / W)
    unwrapped = np.concatenate([path[:1], path[:1] + np.cumsum(steps, axis=0)], axis=0)
    lo = np.floor(unwrapped.min(0) / W).astype(int)
    hi = np.floor(unwrapped.max(0) / W).astype(int)
    return [unwrapped - W * np.array([kx, ky]) for kx in range(lo[0], hi[0] + 1) for ky in range(lo[1], hi[1] + 1)]


def _agent_colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(0.1 + 0.8 * i / max(1, n - 1)) for i in range(n)]


def _setup_axes(ax: Any, W: float, title: Optional[str]) -> None:
    ax.set_xlim(0, W)
    ax.set_ylim(0, W)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)


def _draw_paths(ax: Any, traj: Trajectory, upto: Optional[int] = None, tail: Optional[int] = None) -> None:
    """Paths up to step ``upto`` (inclusive; None: all), the last ``tail`` steps only if given."""
    W, torus = traj.world_size, traj.torus
    T1 = traj.positions.shape[0]
    end = T1 if upto is None else upto + 1
    begin = 0 if tail is None else max(0, end - 1 - tail)
    N = traj.positions.shape[1]
    colors = _agent_colors(N)
    lw = 1.2 if N <= 20 else 0.6
    for i in range(N):
        for seg in _torus_copies(traj.positions[begin:end, i], W, torus):
            ax.plot(seg[:, 0], seg[:, 1], color=colors[i], lw=lw, alpha=0.8, solid_capstyle="round")
    for kind, track in traj.task_positions.items():
        body_colors = _body_colors(traj, kind, track.shape[1])
        for m in range(track.shape[1]):
            for seg in _torus_copies(track[begin:end, m], W, torus):
                ax.plot(seg[:, 0], seg[:, 1], color=body_colors[m], lw=1.6, alpha=0.9)


_GROUP_COLORS = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink")


def _body_groups(env: Any) -> dict[str, np.ndarray]:
    """``env.task_body_groups()`` as numpy arrays (``{}`` for tasks without the optional hook)."""
    groups = getattr(env, "task_body_groups", None)
    if not callable(groups):
        return {}
    return {kind: g.detach().cpu().numpy() for kind, g in groups().items()}


def _body_colors(traj: Trajectory, kind: str, num: int) -> list:
    """One colour per body of type ``kind``: red, or the colour of its group."""
    groups = traj.body_groups.get(kind)
    if groups is None:
        return ["tab:red"] * num
    return [_GROUP_COLORS[int(g) % len(_GROUP_COLORS)] for g in groups]


def _draw_markers(ax: Any, traj: Trajectory, t_end: int, show_start: bool) -> None:
    N = traj.positions.shape[1]
    colors = _agent_colors(N)
    size = 28 if N <= 20 else 10
    if show_start:
        p0 = traj.positions[0]
        ax.scatter(
            p0[:, 0],
            p0[:, 1],
            s=size,
            facecolors="none",
            edgecolors=colors,
            linewidths=1.0,
            label="agent start",
            zorder=3,
        )
    pt = traj.positions[t_end]
    ax.scatter(pt[:, 0], pt[:, 1], s=size, c=colors, edgecolors="black", linewidths=0.4, label="agent end", zorder=4)
    for kind, track in traj.task_positions.items():
        body_colors = _body_colors(traj, kind, track.shape[1])
        if show_start:
            e0 = track[0]
            ax.scatter(e0[:, 0], e0[:, 1], s=40, marker="x", c=body_colors, label=f"{kind} start", zorder=3)
        et = track[t_end]
        ax.scatter(
            et[:, 0],
            et[:, 1],
            s=90,
            marker="*",
            c=body_colors,
            edgecolors="black",
            linewidths=0.4,
            label=f"{kind} end",
            zorder=5,
        )
        if traj.catch_radius:
            from matplotlib.patches import Circle

            for e in et:
                ax.add_patch(Circle((e[0], e[1]), traj.catch_radius, fill=False, color="tab:red", lw=0.6, alpha=0.7))


def _default_title(traj: Trajectory, t: Optional[int] = None) -> str:
    T = traj.num_steps if t is None else t
    ret = traj.rewards[:T].sum()
    text = f"{traj.task}: N={traj.positions.shape[1]}, step {T}/{traj.num_steps}, return {ret:.2f}"
    if traj.caught is not None and traj.caught.size:
        text += f", catches {int(traj.caught[:T].sum())}"
    return text


def _atomic_target(path: Union[str, os.PathLike]) -> tuple[Path, Path]:
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.stem}.tmp{os.getpid()}{target.suffix}")
    return target, tmp


def render_episode(
    source: Union[Trajectory, Any],
    path: Union[str, os.PathLike],
    policy_fn: Optional[Policy] = None,
    *,
    world: int = 0,
    start: str = "circle",
    seed: Optional[int] = 0,
    title: Optional[str] = None,
    figsize: tuple[float, float] = (5.0, 5.0),
    dpi: int = 100,
    legend: bool = True,
) -> Path:
    """Draw one episode as a picture (PNG, or any format matplotlib infers from ``path``); returns the path.

    ``source``: a :class:`Trajectory`, or a swarm env (then :func:`rollout` records world ``world`` with
    ``policy_fn``, ``start`` and ``seed``). Torus wraps are drawn without streaks (module docstring).
    """
    traj = _as_trajectory(source, policy_fn, world, start, seed)
    fig = _figure(figsize, dpi)
    ax = fig.add_subplot(1, 1, 1)
    _setup_axes(ax, traj.world_size, title if title is not None else _default_title(traj))
    _draw_paths(ax, traj)
    _draw_markers(ax, traj, traj.positions.shape[0] - 1, show_start=True)
    if legend:
        ax.legend(loc="upper right", fontsize=6, framealpha=0.7, markerscale=0.7)
    fig.tight_layout()
    target, tmp = _atomic_target(path)
    try:
        fig.savefig(tmp, format=target.suffix.lstrip(".").lower() or "png")
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return target


def animation_frames(num_steps: int, every: int = 1) -> list[int]:
    """The steps :func:`render_animation` draws: ``0, every, 2 every, ...`` and always the last step ``T``."""
    if every < 1:
        raise ValueError(f"every: expected an int >= 1, got {every}")
    frames = list(range(0, num_steps + 1, every))
    if frames[-1] != num_steps:
        frames.append(num_steps)
    return frames


def _canvas_rgb(fig: Any) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def render_animation(
    source: Union[Trajectory, Any],
    path: Union[str, os.PathLike],
    policy_fn: Optional[Policy] = None,
    *,
    world: int = 0,
    start: str = "circle",
    seed: Optional[int] = 0,
    fps: int = 10,
    every: int = 1,
    tail: Optional[int] = None,
    figsize: tuple[float, float] = (4.0, 4.0),
    dpi: int = 80,
) -> Path:
    """Write an animated GIF of one episode (one frame per :func:`animation_frames`); returns the path.

    ``source`` as in :func:`render_episode`. ``tail``: draw only the last ``tail`` steps of each path
    (``None``: the whole path so far). ``fps``: frames per second of the GIF (loops forever).
    """
    from PIL import Image

    traj = _as_trajectory(source, policy_fn, world, start, seed)
    fig = _figure(figsize, dpi)
    ax = fig.add_subplot(1, 1, 1)
    images = []
    for t in animation_frames(traj.num_steps, every):
        ax.clear()
        _setup_axes(ax, traj.world_size, _default_title(traj, t))
        _draw_paths(ax, traj, upto=t, tail=tail)
        _draw_markers(ax, traj, t, show_start=tail is None)
        images.append(Image.fromarray(_canvas_rgb(fig)).convert("P", palette=Image.Palette.ADAPTIVE, colors=128))
    target, tmp = _atomic_target(path)
    try:
        images[0].save(
            tmp,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=max(1, int(round(1000 / fps))),
            loop=0,
            disposal=1,
        )
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return target


def render_frame(
    env: Any,
    world: int = 0,
    final_state: Optional[dict] = None,
    figsize: tuple[float, float] = (4.0, 4.0),
    dpi: int = 80,
) -> np.ndarray:
    """``[H, W, 3]`` uint8 picture of world ``world`` of ``env`` now (agents, task bodies).

    ``final_state``: ``{"final_positions": [B, N, 2], "final_<type>_positions": [B, M, 2], ...}`` (the
    ``final_*_positions`` of a step's ``info``) to draw instead of the current state (the adapters pass it
    right after an episode ended).
    """
    final = final_state or {}
    pos = final.get("final_positions", env.positions)[world].detach().cpu().numpy()
    bodies = {
        kind: final.get(f"final_{kind}_positions", p)[world].detach().cpu().numpy()[None]
        for kind, p in env.task_positions().items()
    }
    traj = Trajectory(
        positions=pos[None],
        rewards=np.zeros(0),
        world_size=float(env.world_size),
        torus=bool(env.torus),
        task=getattr(env, "name", "swarm"),
        task_positions=bodies,
        catch_radius=env.catch_radius,
        body_groups=_body_groups(env),
    )
    fig = _figure(figsize, dpi)
    ax = fig.add_subplot(1, 1, 1)
    _setup_axes(ax, traj.world_size, f"{traj.task}: step {int(env.elapsed[world])}")
    _draw_markers(ax, traj, 0, show_start=False)
    return _canvas_rgb(fig)
