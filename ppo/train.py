"""PPO training loop (CleanRL ``ppo_continuous_action`` structure, on swarm observation graphs).

One iteration::

    1. anneal the learning rate:           lr = (1 - (iteration - 1) / num_iterations) * learning_rate
    2. reset the worlds (reset_each_iteration, seeded by (seed, iteration)) and the return accumulators
    3. rollout of T = num_steps steps in B worlds:
         normalize the observation graph (update the running statistics, clip +-obs_clip)
         sample actions from the Gaussian policy, step the env (autoreset)
         scale the reward by the running std of the discounted return (one accumulator per world)
         where an episode ended: value of info["final_obs"] for the truncation bootstrap
    4. GAE(gamma, lambda) on the scaled rewards; returns = advantages + values (with normalize_value, the
       critic's outputs are mapped back from the running statistics of the returns, which it learns in)
    5. update_epochs passes over the T*B graphs in num_minibatches minibatches of whole graphs:
         per-minibatch advantage normalization, clipped surrogate, (clipped) value loss,
         entropy bonus, global grad-norm clip, Adam step; optional early stop on approx. KL
         (algo.name = "trl": the unclipped surrogate of the policy projected onto a trust region around
         the rollout's, plus a regression loss, see ppo.trust_region; log_std takes its projection after)
    6. log, evaluate every eval_every iterations, checkpoint every checkpoint_every iterations

Reliability: checkpoints are written atomically at iteration boundaries and hold everything the
next iteration depends on (model, optimizer, normalizers, return accumulators, counters, RNG
states, the env state when episodes run across iterations, the config); the previous one is kept
(``checkpoint.prev.pt``) and resumed from, with a warning, when the latest is damaged. Rerunning on
the same run directory resumes; a resumed run ends bit-identical to an uninterrupted one on the CPU.
A non-finite observation, action, loss or gradient raises :class:`NonFiniteError`; nothing is saved
after it, so the last good checkpoint stays.

Devices: ``train.device`` (cpu | cuda | auto) is the one source of the run's device. The env is made
on it (``swarm.make(..., device=...)``; an ``env.options.device`` naming another device is a
:class:`ConfigError`), and the rollout buffers, normalizers, policy, minibatches, evaluations and the
training generator live there. Checkpoints load onto the configured device (``map_location``), so a
run resumes or evaluates on another device than it was written on; a CUDA run is not bit-identical
to a CPU run (other kernels, another generator).
"""

from __future__ import annotations

import csv
import io
import math
import os
import random
import time
import warnings
from typing import Any, Callable, Optional

import numpy as np
import torch
from torch import Tensor

from graphblocks import AnyGraph, InputError, feature_fields

from .algorithm import GraphStore, compute_gae, normalize_advantages, ppo_loss
from .checkpoint import atomic_write_text, read_checkpoint, remove_stale_temporaries, save_checkpoint
from .config import Config, config_diff, save_config
from .errors import CheckpointError, ConfigError, NonFiniteError
from .evaluate import (
    combine_episode_results,
    info_metrics,
    policy_action_fn,
    protocol_metrics,
    run_episodes,
    world_batches,
)
from .normalization import GraphNormalizer, RewardScaler, ValueNormalizer
from .policy import GNNActorCritic
from .trust_region import entropy_bound, initial_entropy, project_cov, project_entropy, trl_loss

__all__ = [
    "NonFiniteError",
    "Trainer",
    "generator_seed",
    "make_env",
    "minibatch_graphs",
    "reset_seed",
    "resolve_device",
    "train",
]

EnvFactory = Callable[..., Any]

CHECKPOINT = "checkpoint.pt"
CONFIG = "config.toml"
METRICS = "metrics.csv"
PLOTS = ("learning_curve.png", "eval_episode.png")  # written last, by write_plots

#: Config keys that may change when a run is resumed (they do not affect the learning state; a new
#: train.device, train.num_threads or policy.compile changes the float rounding from there on, not what
#: is learned; a new train.num_iterations needs --extend, see Trainer.try_resume).
RESUMABLE_CHANGES = {
    "train.num_iterations",
    "train.progress",
    "train.tensorboard",
    "train.plots",
    "train.eval_every",
    "train.checkpoint_every",
    "train.stop_metric",
    "train.stop_threshold",
    "train.stop_below",
    "eval.episodes",
    "eval.confidence",
    "eval.agent_counts",
    "eval.max_batch_agents",
    "train.device",
    "train.num_threads",
    "policy.compile",
}


def _resumable_change(key: str) -> bool:
    """Whether a changed config key may differ on resume: :data:`RESUMABLE_CHANGES`, and a team's ``scripted``
    table (``teams.<name>.scripted``: the stand-in the evaluations play against, not what is learned)."""
    return key in RESUMABLE_CHANGES or (key.startswith("teams.") and key.endswith(".scripted"))


def _swarm_make(*args: Any, **kwargs: Any) -> Any:
    import swarm  # imported here so that ppo imports without the swarm package

    return swarm.make(*args, **kwargs)


def resolve_device(config: Config) -> torch.device:
    """The run's device: ``train.device`` with ``auto`` resolved (cuda if available, else cpu).

    Raises :class:`ConfigError` for ``cuda`` on a machine without CUDA, and for an ``env.options.device``
    that contradicts it (the env's device is derived from ``train.device``; the option may only repeat it).
    """
    name = config.train.device
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            "train.device: 'cuda' was asked for, but torch.cuda.is_available() is False "
            "(use 'cpu', or 'auto' for cuda where there is one)"
        )
    device = torch.device(name)
    env_device = config.env.options.get("device")
    if env_device is not None:
        try:
            asked = torch.device(env_device)
        except (RuntimeError, TypeError):
            raise ConfigError(f"env.options.device: expected a device name, got {env_device!r}") from None
        # "cuda" means the current CUDA device; an explicit index other than 0 is another device.
        if asked.type != device.type or (asked.index is not None and asked.index != (device.index or 0)):
            raise ConfigError(
                f"env.options.device: {env_device!r} contradicts train.device = "
                f"{config.train.device!r} (here {device}); the env runs on train.device, "
                "so drop env.options.device or set train.device"
            )
    return device


def make_env(
    config: Config,
    num_envs: Optional[int] = None,
    num_agents: Optional[int] = None,
    factory: Optional[EnvFactory] = None,
    device: Optional[torch.device] = None,
) -> Any:
    """``swarm.make(task, num_envs=..., num_agents=..., **env.options, device=...)`` (or ``factory``).

    ``device``: the env's device (default: :func:`resolve_device` of the config). An invalid option
    raises :class:`ConfigError` naming its config key (``env.options.world_size: ...``).
    """
    factory = factory or _swarm_make
    options = dict(config.env.options)
    options["device"] = str(device if device is not None else resolve_device(config))
    try:
        return factory(
            config.env.task,
            num_envs=num_envs or config.env.num_envs,
            num_agents=num_agents or config.env.num_agents,
            **options,
        )
    except InputError as e:  # swarm.ConfigError: the message starts with the env's own option name
        field = str(e).split(":", 1)[0].strip()
        if field in ("num_envs", "num_agents"):
            given = num_envs if field == "num_envs" else num_agents
            key = field if given is not None else f"env.{field}"  # an argument of the caller, or the config's
            raise ConfigError(f"{key}{str(e)[len(field) :]}") from None
        if field in options:
            raise ConfigError(f"env.options.{e}") from None
        raise ConfigError(f"env.options: {e}") from None


def reset_seed(seed: int, iteration: int) -> int:
    """The env reset seed of an iteration: independent streams per (seed, iteration)."""
    return int(np.random.SeedSequence([seed, iteration]).generate_state(1)[0])


def generator_seed(seed: int, iteration: int) -> int:
    """The training generator's seed after ``iteration`` when its saved state cannot be restored (a
    checkpoint from another kind of device); a stream apart from the env's :func:`reset_seed`."""
    return int(np.random.SeedSequence([seed, iteration, 1]).generate_state(1)[0])


def minibatch_graphs(num_graphs: int, num_agents: int, num_minibatches: int, max_agents: int) -> int:
    """Graphs per PPO minibatch: ``num_graphs // num_minibatches``, fewer where that many graphs of
    ``num_agents`` agents would hold more than ``max_agents`` agent-samples (0: no limit); at least 1."""
    size = max(1, num_graphs // num_minibatches)
    if max_agents > 0:
        size = max(1, min(size, max_agents // num_agents))
    return size


def check_finite_graph(graph: AnyGraph, what: str) -> None:
    """Raise :class:`NonFiniteError` naming the field of ``graph`` that holds NaN/inf."""
    for name, x in feature_fields(graph).items():
        if x is not None and x.numel() and not bool(torch.isfinite(x).all()):
            raise NonFiniteError(f"non-finite value in the {what} ({name})")


def _raise_non_finite(loss: Tensor, grad_norm: Tensor, stats: dict[str, Tensor], epoch: int) -> None:
    """Raise :class:`NonFiniteError` for a minibatch whose loss or gradient norm is NaN/inf."""
    if not bool(torch.isfinite(loss.detach())):
        raise NonFiniteError(
            f"non-finite loss ({float(loss.detach())}) in epoch {epoch + 1}: "
            + ", ".join(f"{k}={float(v):.4g}" for k, v in stats.items())
        )
    raise NonFiniteError(f"non-finite gradient norm ({float(grad_norm)}) in epoch {epoch + 1}")


def capture_env_state(env: Any) -> dict[str, Any]:
    """The env state needed to continue its episodes exactly.

    ``env.get_state()`` where the env has it (every ``swarm`` env: positions, velocities, step
    counters, return accumulators, start mode, generator state and the task state such as pursuit's
    evaders), restored by ``env.load_state`` (or ``env.set_state(state)``): a resumed run is then
    bit-identical. Other envs (without ``get_state``): their public state tensors (``positions``,
    ``velocities``, ``elapsed``) and the state of ``env.generator``; a warning says once that the
    task state of a heterogeneous env is then not captured.
    """
    get_state = getattr(env, "get_state", None)
    if callable(get_state):
        return {"kind": "get_state", "state": get_state()}
    state: dict[str, Any] = {"kind": "fields", "fields": {}}
    for name in ("positions", "velocities", "elapsed"):
        value = getattr(env, name, None)
        if isinstance(value, Tensor):
            state["fields"][name] = value.clone()
    generator = getattr(env, "generator", None)
    if isinstance(generator, torch.Generator):
        state["generator"] = generator.get_state()
    if getattr(env, "is_hetero", False):
        warnings.warn(
            "the env has no get_state(): its task state (e.g. evaders) is not checkpointed, "
            "so a resumed run is not bit-identical to an uninterrupted one",
            stacklevel=3,
        )
    return state


def restore_env_state(env: Any, state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_env_state`."""
    if state["kind"] == "get_state":
        load_state = getattr(env, "load_state", None)
        if callable(load_state):
            load_state(state["state"])
        else:
            env.set_state(state["state"])
        return
    env.set_state(**state["fields"])
    if "generator" in state:
        env.generator.set_state(state["generator"].cpu())  # generator states are CPU byte tensors


def _with_generator_of(env_state: dict[str, Any], env: Any, seed: int) -> dict[str, Any]:
    """``env_state`` with the generator state replaced by that of ``env``'s own generator reseeded with
    ``seed`` (a generator state saved on another kind of device does not fit this env's generator)."""
    env.generator.manual_seed(seed)
    if env_state["kind"] == "get_state":
        return {**env_state, "state": {**env_state["state"], "generator": env.generator.get_state()}}
    return {k: v for k, v in env_state.items() if k != "generator"}


def learner_state(learner: Any) -> dict[str, Any]:
    """The learning state of one policy (a :class:`Trainer`, or a team of :mod:`ppo.teams`): its ``policy``,
    ``optimizer``, ``obs_normalizer``, ``reward_scaler``, ``value_normalizer`` and ``episode_returns``."""
    return {
        "model": learner.policy.state_dict(),
        "optimizer": learner.optimizer.state_dict(),
        "obs_normalizer": learner.obs_normalizer.state_dict(),
        "reward_scaler": learner.reward_scaler.state_dict(),
        "value_normalizer": learner.value_normalizer.state_dict(),
        "episode_returns": learner.episode_returns.clone(),
    }


def load_learner_state(learner: Any, state: dict[str, Any]) -> None:
    """Inverse of :func:`learner_state`, onto the learner's device."""
    learner.policy.load_state_dict(state["model"])  # copies into the parameters, on their device
    learner.optimizer.load_state_dict(state["optimizer"])  # casts its state to the parameters' device
    for group in learner.optimizer.param_groups:  # checkpoints from before foreach=True: the same numbers
        group["foreach"] = True
    learner.obs_normalizer.load_state_dict(state["obs_normalizer"])
    learner.reward_scaler.load_state_dict(state["reward_scaler"])
    if "value_normalizer" in state:  # checkpoints from before ppo.normalize_value have none
        learner.value_normalizer.load_state_dict(state["value_normalizer"])
    device = learner.episode_returns.device
    learner.episode_returns = state["episode_returns"].to(device=device, dtype=torch.float64).clone()


#: ``(applies(config), Trainer subclass)``: the first that applies is what ``Trainer(config, ...)`` builds.
TRAINER_KINDS: list[tuple[Callable[[Config], bool], type]] = []


class Trainer:
    """State and loop of one training run in ``run_dir`` (see the module docstring).

    ``env_factory`` replaces ``swarm.make`` (tests use small fake envs). The constructor checks the
    whole config (the device, the env options, ``eval.agent_counts``, ``train.stop_metric``, the rollout
    length) and raises
    :class:`ConfigError` naming the key before it creates ``run_dir``; it writes nothing else.
    """

    def __new__(cls, config: Config, *args: Any, **kwargs: Any) -> Trainer:
        # Trainer(config) builds the subclass the config asks for (TRAINER_KINDS; ppo.teams registers
        # its TeamTrainer for configs with [teams], and the ppo package always imports ppo.teams).
        if cls is Trainer:
            for applies, kind in TRAINER_KINDS:
                if applies(config):
                    return super().__new__(kind)
            if getattr(config, "teams", None):
                raise ConfigError("teams: the team trainer is not loaded (import ppo.teams)")
        return super().__new__(cls)

    def __init__(
        self, config: Config, run_dir: str, env_factory: Optional[EnvFactory] = None, log: Callable[[str], None] = print
    ) -> None:
        self.config = config
        self.run_dir = run_dir
        self.env_factory = env_factory
        self.log = log
        # Everything is validated before the run directory is created (at the end), the env options
        # and the evaluation swarm sizes included.
        self.device = resolve_device(config)
        c = config
        for m in c.eval.agent_counts:
            try:
                make_env(c, num_envs=c.eval.episodes, num_agents=m, factory=env_factory, device=self.device)
            except ConfigError as e:
                raise ConfigError(f"eval.agent_counts: {m} agents: {e}") from None
        if c.train.num_threads:
            torch.set_num_threads(c.train.num_threads)

        # ---- seeding: torch (CPU) for the initialization, a dedicated generator on the run's device
        # for actions and minibatches (on the CPU the same stream as ever; on CUDA another one)
        random.seed(c.train.seed)
        np.random.seed(c.train.seed)
        torch.manual_seed(c.train.seed)
        self.generator = torch.Generator(device=self.device).manual_seed(c.train.seed)

        # ---- env
        self.env = make_env(c, factory=env_factory, device=self.device)
        self.num_envs, self.num_agents, self.action_size = self.env.num_envs, self.env.num_agents, self.env.action_size
        max_steps = int(self.env.max_steps)
        if c.train.reset_each_iteration and c.ppo.num_steps % max_steps != 0:
            raise ConfigError(
                f"ppo.num_steps: with train.reset_each_iteration = true it must be a multiple of the episode "
                f"length ({max_steps}), got {c.ppo.num_steps}; set train.reset_each_iteration = false to run "
                "episodes across iterations"
            )
        if c.ppo.agent_rewards:
            if c.policy.value_mode != "node":
                raise ConfigError(
                    "ppo.agent_rewards: needs policy.value_mode = 'node' (one value per agent), "
                    f"got {c.policy.value_mode!r}"
                )
            if not getattr(getattr(self.env, "config", None), "agent_rewards", False):
                raise ConfigError(
                    f"ppo.agent_rewards: the {c.env.task!r} env returns no per-agent rewards "
                    "(box_clustering: set env.options.agent_rewards = true)"
                )
        self.next_obs = self.env.reset(seed=reset_seed(c.train.seed, 0), start=c.train.start)
        graphs = c.ppo.num_steps * self.num_envs
        size = minibatch_graphs(graphs, self.num_agents, c.ppo.num_minibatches, c.ppo.max_minibatch_agents)
        if size < max(1, graphs // c.ppo.num_minibatches):  # say so: the count of Adam steps changes
            self.log(
                f"ppo.max_minibatch_agents = {c.ppo.max_minibatch_agents}: {math.ceil(graphs / size)} minibatches "
                f"of {size} graph(s) of {self.num_agents} agents per epoch instead of ppo.num_minibatches = "
                f"{c.ppo.num_minibatches}"
            )

        self._build_learners()

        # ---- counters and logs
        self.iteration = 0  # completed iterations
        self.global_step = 0  # env steps summed over worlds
        self.elapsed = 0.0  # training wall time over all sessions (s)
        self.rows: list[dict[str, Any]] = []
        self.episode_returns = torch.zeros(self.num_envs, dtype=torch.float64, device=self.device)  # raw, for logging
        self.resumed = False
        if c.train.stop_metric:  # the metric names come from an evaluation: one episode of the initial policy
            self._should_stop(self.evaluate(episodes=1))
        os.makedirs(run_dir, exist_ok=True)

    def _build_learners(self) -> None:
        """The model (initialized on the CPU, then moved), its optimizer and the normalizers."""
        c = self.config
        self.policy = GNNActorCritic(self.next_obs, self.action_size, c.policy, agent_type=self.env.agent_type).to(
            self.device
        )
        # foreach: the multi-tensor Adam, the same numbers as the per-parameter loop (torch's CPU default),
        # 1.7x faster on the policy's 49 small parameters
        self.optimizer = torch.optim.Adam(
            self.policy.parameters(), lr=c.ppo.learning_rate, eps=c.ppo.adam_eps, foreach=True
        )
        self.obs_normalizer = GraphNormalizer(
            self.next_obs, clip=c.ppo.obs_clip, epsilon=c.ppo.norm_epsilon, enabled=c.ppo.normalize_obs
        )
        self.reward_scaler = RewardScaler(
            self.num_envs * (self.num_agents if c.ppo.agent_rewards else 1),  # one return per reward stream
            c.ppo.gamma,
            clip=c.ppo.reward_clip,
            epsilon=c.ppo.norm_epsilon,
            enabled=c.ppo.normalize_reward,
            device=self.device,
        )
        self.value_normalizer = ValueNormalizer(
            epsilon=c.ppo.norm_epsilon, enabled=c.ppo.normalize_value, device=self.device
        )

    # ------------------------------------------------------------------ paths
    def path(self, name: str) -> str:
        return os.path.join(self.run_dir, name)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        state = {
            "format": 1,
            "device": str(self.device),  # where the generator states below come from
            "config": self.config.to_dict(),
            "iteration": self.iteration,
            "global_step": self.global_step,
            "elapsed": self.elapsed,
            **learner_state(self),
            "rng": {
                "generator": self.generator.get_state(),
                "torch": torch.get_rng_state(),
                "numpy": np.random.get_state(),
                "python": random.getstate(),
            },
            "policy_meta": {
                "action_size": self.action_size,
                "agent_type": self.env.agent_type,
                "num_agents": self.num_agents,
            },
            "num_threads": torch.get_num_threads(),  # another count rounds differently (not bit-identical)
        }
        if not self.config.train.reset_each_iteration:
            # Episodes run across iterations: the env state is part of the learning state.
            state["next_obs"] = self.next_obs
            state["env_state"] = capture_env_state(self.env)
        return state

    def save(self) -> None:
        save_checkpoint(self.path(CHECKPOINT), self.state_dict())

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` onto this trainer's device, whichever device wrote it.

        Written on another kind of device (cpu <-> cuda), the generator states do not fit this
        device's generators: the training and env generators are then reseeded from
        ``(seed, iteration)`` (:func:`generator_seed`, :func:`reset_seed`) with a warning, and the run
        continues, not bit-identically.
        """
        self.iteration = int(state["iteration"])
        self.global_step = int(state["global_step"])
        self.elapsed = float(state["elapsed"])
        load_learner_state(self, state)
        rng = state["rng"]
        # RNG states are CPU byte tensors to the setters, wherever map_location put them.
        torch.set_rng_state(rng["torch"].cpu())
        np.random.set_state(rng["numpy"])
        random.setstate(rng["python"])
        same_device_type = torch.device(state.get("device", "cpu")).type == self.device.type
        if same_device_type:
            self.generator.set_state(rng["generator"].cpu())
        else:
            warnings.warn(
                f"the checkpoint was written on {state.get('device')}, this run is on {self.device}: "
                "its generators are reseeded, so it does not continue bit-identically",
                stacklevel=2,
            )
            self.generator.manual_seed(generator_seed(self.config.train.seed, self.iteration))
        if not self.config.train.reset_each_iteration:
            env_state = state["env_state"]
            if not same_device_type:
                env_state = _with_generator_of(env_state, self.env, reset_seed(self.config.train.seed, self.iteration))
            restore_env_state(self.env, env_state)
            self.next_obs = state["next_obs"].to(self.device)

    def try_resume(self, extend: bool = False) -> bool:
        """Resume from ``run_dir/checkpoint.pt`` (or the previous checkpoint, with a warning, when it is
        damaged) if there is one; returns whether it did.

        A changed config is refused (:class:`ConfigError` naming the key) except the run-control keys
        of :data:`RESUMABLE_CHANGES`. A new ``train.num_iterations`` changes the learning-rate schedule
        (with ``ppo.anneal_lr``), so it needs ``extend=True`` (``--extend``): the remaining iterations
        then take the rates of a run of the new length (:meth:`learning_rate`). Warns when this process has
        another torch thread count than the one that wrote the checkpoint, and when ``metrics.csv``
        lacks rows of the iterations done (deleted or truncated by hand).
        """
        if self.resumed:  # already done (ppo.sweep resumes, then runs)
            return True
        try:
            state, path = read_checkpoint(self.path(CHECKPOINT), map_location=self.device)
        except FileNotFoundError:
            return False
        saved = Config.from_dict(state["config"])
        changed = [k for k in config_diff(saved, self.config) if not _resumable_change(k)]
        if changed:
            raise ConfigError(
                f"{changed[0]}: the run in {self.run_dir} was trained with a different value "
                f"({len(changed)} key(s) differ: {changed}); use a new --out directory"
            )
        self._check_new_length(saved.train.num_iterations, int(state["iteration"]), extend)
        self.load_state_dict(state)
        threads = state.get("num_threads")
        if threads is not None and threads != torch.get_num_threads():
            warnings.warn(
                f"{path} was written with {threads} torch threads and this process has "
                f"{torch.get_num_threads()}: the run continues, but not bit-identically to an "
                f"uninterrupted one (set train.num_threads={threads} to keep that)",
                stacklevel=2,
            )
        self.rows = self._resumed_rows()
        self.resumed = True
        return True

    def _check_new_length(self, saved_iterations: int, done: int, extend: bool) -> None:
        """Refuse a new ``train.num_iterations`` on resume at iteration ``done`` unless ``extend``
        (see :meth:`try_resume`)."""
        new = self.config.train.num_iterations
        if new == saved_iterations or new <= done:  # unchanged, or the run is complete either way
            return
        change = f"{self.run_dir}: train.num_iterations {saved_iterations} -> {new} at iteration {done}"
        if not self.config.ppo.anneal_lr:
            self.log(f"{change} (constant learning rate)")
            return
        rate = self.learning_rate(done + 1)  # of the new schedule
        if not extend:
            raise ConfigError(
                f"train.num_iterations: the run in {self.run_dir} is at iteration {done} of {saved_iterations} "
                f"and anneals its learning rate to 0 over them; to go on to {new}, rerun with --extend (the rate "
                f"then follows a {new}-iteration schedule, {rate:.4g} at iteration {done + 1}), or keep "
                f"train.num_iterations = {saved_iterations}"
            )
        self.log(
            f"{change} (--extend): the learning rate follows the {new}-iteration schedule from here, "
            f"{rate:.4g} at iteration {done + 1}"
        )

    def _resumed_rows(self) -> list[dict[str, Any]]:
        """The metrics rows of the iterations done; warns about the ones metrics.csv has lost."""
        path = self.path(METRICS)
        rows, problem = _read_csv(path)
        rows = [r for r in rows if r["iteration"] <= self.iteration]
        missing = sorted(set(range(1, self.iteration + 1)) - {r["iteration"] for r in rows})
        if self.iteration and (problem or missing):
            lost = f"; the rows of {len(missing)} iteration(s) ({_ranges(missing)}) are lost" if missing else ""
            warnings.warn(
                f"{path}: {problem or 'rows are missing'}{lost}: the run goes on from iteration "
                f"{self.iteration + 1} and rewrites the file with the rows it has",
                stacklevel=3,
            )
        return rows

    # ------------------------------------------------------------------ rollout
    def learning_rate(self, iteration: int) -> float:
        """Learning rate of iteration ``iteration`` (1-based): linear annealing to 0 (CleanRL), from
        ``learning_rate`` at iteration 1 to ``learning_rate / num_iterations`` at the last."""
        c = self.config
        if not c.ppo.anneal_lr:
            return c.ppo.learning_rate
        return (1.0 - (iteration - 1.0) / c.train.num_iterations) * c.ppo.learning_rate

    def rollout(self, iteration: int) -> dict[str, Any]:
        """Collect ``num_steps`` steps in every world; returns the rollout tensors and episode stats."""
        c = self.config
        T, B, N, D = c.ppo.num_steps, self.num_envs, self.num_agents, self.action_size
        node_values = self.policy.value_mode == "node"
        value_shape = (T, B, N) if node_values else (T, B)
        if c.train.reset_each_iteration:
            self.next_obs = self.env.reset(seed=reset_seed(c.train.seed, iteration), start=c.train.start)
            self.reward_scaler.reset()
            self.episode_returns.zero_()

        graphs: list[AnyGraph] = []
        device = self.device
        actions = torch.zeros(T, B, N, D, device=device)
        log_probs = torch.zeros(T, B, N, device=device)
        values = torch.zeros(value_shape, device=device)
        final_values = torch.zeros(value_shape, device=device)  # V(final_obs) where an episode ended at t
        agent_rewards = c.ppo.agent_rewards  # rewards [T, B, N] from info["agent_reward"] (value_mode node)
        raw_rewards = torch.zeros(T, B, dtype=torch.float64, device=device)
        rewards = torch.zeros((T, B, N) if agent_rewards else (T, B), device=device)
        terminated = torch.zeros(T, B, dtype=torch.bool, device=device)
        dones = torch.zeros(T, B, dtype=torch.bool, device=device)
        ep_returns, ep_final_rewards = [], []
        ep_metrics: dict[str, list[Tensor]] = {}

        obs_raw = self.next_obs
        for t in range(T):
            check_finite_graph(obs_raw, "observation")
            obs = self.obs_normalizer.normalize(obs_raw, update=True)
            graphs.append(obs)
            action, log_prob, value = self.policy.act(obs, generator=self.generator)
            if not bool(torch.isfinite(action).all()):
                raise NonFiniteError("non-finite action from the policy (its parameters hold NaN/inf?)")
            actions[t] = action.view(B, N, D)
            log_probs[t] = log_prob.view(B, N)
            values[t] = self.value_normalizer.denormalize(value).view(value_shape[1:])

            obs_raw, reward, term, trunc, info = self.env.step(action.view(B, N, D))
            done = term | trunc
            raw_rewards[t] = reward.to(torch.float64)
            if agent_rewards:
                per_agent = info["agent_reward"]  # [B, N]
                scaled = self.reward_scaler(per_agent.reshape(-1), done.repeat_interleave(N))
                rewards[t] = scaled.view(B, N).to(rewards.dtype)
            else:
                rewards[t] = self.reward_scaler(reward, done).to(rewards.dtype)
            terminated[t], dones[t] = term, done
            if "final_obs" in info:
                final_obs = info["final_obs"]
                check_finite_graph(final_obs, "final observation")
                with torch.no_grad():
                    v_final = self.policy.value(self.obs_normalizer.normalize(final_obs, update=False))
                final_values[t] = self.value_normalizer.denormalize(v_final).view(value_shape[1:])

            # episode statistics (unscaled rewards) for logging
            self.episode_returns += reward.to(torch.float64)
            if bool(done.any()):
                ep_returns.append(self.episode_returns[done].clone())
                ep_final_rewards.append(reward[done].to(torch.float64))
                for key, v in info_metrics(info, B).items():
                    ep_metrics.setdefault(key, []).append(v[done])
                self.episode_returns = torch.where(done, torch.zeros_like(self.episode_returns), self.episode_returns)
        self.next_obs = obs_raw

        # V of the successor of each step: V(o_{t+1}); V(final_obs) where an episode ended at t. When every
        # episode ended at the last step (reset_each_iteration), V(o_T) is not used and not computed.
        if bool(dones[-1].all()):
            last_value = final_values[-1]
        else:
            with torch.no_grad():
                last_value = self.value_normalizer.denormalize(
                    self.policy.value(self.obs_normalizer.normalize(obs_raw, update=False))
                )
        next_values = torch.cat([values[1:], last_value.view((1,) + value_shape[1:])], 0)
        done_mask = dones.view((T, B) + (1,) * (len(value_shape) - 2))
        next_values = torch.where(done_mask, final_values, next_values)

        stats: dict[str, float] = {"mean_reward": float(raw_rewards.mean())}
        if ep_returns:
            stats["episode_return"] = float(torch.cat(ep_returns).mean())
            stats["episode_final_reward"] = float(torch.cat(ep_final_rewards).mean())
            stats["episodes"] = float(torch.cat(ep_returns).numel())
            for key, parts in ep_metrics.items():
                stats[f"episode_{key}"] = float(torch.cat(parts).mean())
        return {
            "graphs": graphs,
            "actions": actions,
            "log_probs": log_probs,
            "values": values,
            "next_values": next_values,
            "rewards": rewards,
            "terminated": terminated,
            "dones": dones,
            "stats": stats,
        }

    # ------------------------------------------------------------------ update
    def update(self, data: dict[str, Any]) -> dict[str, float]:
        c = self.config.ppo
        T, B, N, D = c.num_steps, self.num_envs, self.num_agents, self.action_size
        node_values = self.policy.value_mode == "node"
        rewards, terminated, dones = data["rewards"], data["terminated"], data["dones"]
        if node_values:  # MAPPO-style: every agent gets the shared world reward (ppo.agent_rewards: its own)
            if rewards.dim() == 2:
                rewards = rewards.unsqueeze(-1).expand(T, B, N)
            terminated = terminated.unsqueeze(-1).expand(T, B, N)
            dones = dones.unsqueeze(-1).expand(T, B, N)
        advantages, returns = compute_gae(
            rewards, data["values"], data["next_values"], terminated, dones, c.gamma, c.gae_lambda
        )

        # Flatten to graphs: graph id g = t * B + b (the GraphStore order).
        G = T * B
        store = GraphStore(data["graphs"])
        b_actions = data["actions"].reshape(G, N, D)
        b_log_probs = data["log_probs"].reshape(G, N)
        # The critic's units (ppo.normalize_value: returns standardized with statistics that include them)
        self.value_normalizer.update(returns)
        b_values = self.value_normalizer.normalize(data["values"]).reshape(G, -1)  # [G, N] or [G, 1]
        b_advantages = advantages.reshape(G, -1)
        b_returns = self.value_normalizer.normalize(returns).reshape(G, -1)

        minibatch_size = minibatch_graphs(G, N, c.num_minibatches, c.max_minibatch_agents)
        algo = self.config.algo
        if algo.name == "trl":  # the trust region's centre: the rollout's Gaussians, fixed for the whole update
            old_means, old_std, min_entropy = self._trust_region_centre(store, minibatch_size)
        params = [p for p in self.policy.parameters()]
        max_norm = c.max_grad_norm if c.max_grad_norm > 0 else math.inf
        # The diagnostics stay tensors until the end of the update (one host sync per minibatch, for
        # the finite check that must come before the step; float64 sums in the order of the Python sums).
        names: list[str] = []
        sums: Optional[Tensor] = None
        count = 0
        for epoch in range(c.update_epochs):
            order = torch.randperm(G, generator=self.generator, device=self.device)
            approx_kls = []
            for start in range(0, G, minibatch_size):
                ids = order[start : start + minibatch_size]
                graph = store.select(ids)
                mb_adv = b_advantages[ids]
                if c.norm_adv:
                    mb_adv = normalize_advantages(mb_adv)
                # one advantage per agent: per-agent [m, N], or the world's advantage for each of its agents
                agent_adv = mb_adv.expand(ids.shape[0], N).reshape(-1)
                if algo.name == "trl":
                    new_mean, new_value = self.policy.mean_and_value(graph)
                    loss, stats = trl_loss(
                        new_mean,
                        self.policy.log_std.exp(),
                        old_means[ids].reshape(-1, D),
                        old_std,
                        b_actions[ids].reshape(-1, D),
                        b_log_probs[ids].reshape(-1),
                        agent_adv,
                        new_value.reshape(-1),
                        b_values[ids].reshape(-1),
                        b_returns[ids].reshape(-1),
                        projection=algo.projection,
                        mean_bound=algo.mean_bound,
                        cov_bound=algo.cov_bound,
                        trust_region_coef=algo.trust_region_coef,
                        min_entropy=min_entropy,
                        clip_coef=c.clip_coef,
                        clip_vloss=c.clip_vloss,
                        vf_coef=c.vf_coef,
                        ent_coef=c.ent_coef,
                    )
                else:
                    new_log_prob, entropy, new_value = self.policy.evaluate_actions(
                        graph, b_actions[ids].reshape(-1, D)
                    )
                    loss, stats = ppo_loss(
                        new_log_prob,
                        b_log_probs[ids].reshape(-1),
                        agent_adv,
                        entropy,
                        new_value.reshape(-1),
                        b_values[ids].reshape(-1),
                        b_returns[ids].reshape(-1),
                        c.clip_coef,
                        c.clip_vloss,
                        c.vf_coef,
                        c.ent_coef,
                    )
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(params, max_norm)
                if not bool(torch.isfinite(loss.detach()) & torch.isfinite(grad_norm)):
                    _raise_non_finite(loss, grad_norm, stats, epoch)
                self.optimizer.step()
                stats["grad_norm"] = grad_norm
                row = torch.stack([v.detach() for v in stats.values()]).to(torch.float64)
                names, sums = list(stats), row if sums is None else sums + row
                count += 1
                approx_kls.append(stats["approx_kl"])
            if c.target_kl > 0 and np.mean(torch.stack(approx_kls).tolist()) > c.target_kl:
                break
        if algo.name == "trl":  # the std is state-independent: the policy takes its projection (ppo.trust_region)
            with torch.no_grad():
                std = project_cov(self.policy.log_std.exp(), old_std, algo.projection, algo.cov_bound)
                self.policy.log_std.copy_(project_entropy(std, min_entropy).log())
        assert sums is not None  # every epoch runs at least one minibatch
        out = {k: v / count for k, v in zip(names, sums.tolist())}
        y_pred, y_true = data["values"].reshape(-1), returns.reshape(-1)
        var_y = float(y_true.var())
        out["explained_variance"] = float("nan") if var_y == 0 else 1.0 - float((y_true - y_pred).var()) / var_y
        out["epochs"] = float(epoch + 1)
        return out

    @torch.no_grad()
    def _trust_region_centre(self, store: GraphStore, minibatch_size: int) -> tuple[Tensor, Tensor, Optional[float]]:
        """TRL: the rollout policy's means ``[G, N, D]`` and std ``[D]`` (its parameters have not changed
        since the rollout), and this iteration's entropy bound (``None`` without entropy control)."""
        ids = torch.arange(store.num_graphs, device=self.device)
        means = torch.cat([self.policy.action_mean(store.select(chunk)) for chunk in ids.split(minibatch_size)])
        a = self.config.algo
        min_entropy = entropy_bound(
            a.entropy_schedule,
            self.iteration + 1,
            self.config.train.num_iterations,
            initial_entropy(self.config.policy.log_std_init, self.action_size),
            self.action_size * a.entropy_target,
            a.entropy_temperature,
        )
        return means.view(store.num_graphs, self.num_agents, self.action_size), self.policy.log_std.exp(), min_entropy

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, num_agents: Optional[int] = None, episodes: Optional[int] = None) -> dict[str, Any]:
        """One evaluation of the protocol (:mod:`ppo.evaluate`): the circle-start trajectory and
        ``episodes`` (default ``eval.episodes``) random starts seeded by ``eval.seed``; the metrics of
        :func:`ppo.evaluate.protocol_metrics`. Touches no training generator (the envs have their own)."""
        for name, value in (("num_agents", num_agents), ("episodes", episodes)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ConfigError(f"{name}: expected an int >= 1, got {value!r}")
        return self.run_protocol(self.action_fn, num_agents, episodes)

    def action_fn(self, seed: int) -> Callable[[Any, Any], Any]:
        """The evaluation's ``act(obs, env)`` (:func:`ppo.evaluate.policy_action_fn` with the ``eval.*``
        action mode; a sampling generator seeded by ``seed``)."""
        e = self.config.eval
        return policy_action_fn(
            self.policy,
            self.obs_normalizer,
            deterministic=e.deterministic,
            seed=seed,
            max_batch_agents=e.max_batch_agents,
        )

    def run_protocol(
        self,
        action_fn: Callable[[int], Callable[[Any, Any], Any]],
        num_agents: Optional[int] = None,
        episodes: Optional[int] = None,
        config: Optional[Config] = None,
    ) -> dict[str, Any]:
        """The evaluation protocol with ``act = action_fn(seed)`` for each env batch (seeded ``eval.seed + k``)
        on the envs of ``config`` (default: the run's); the metrics of :func:`ppo.evaluate.protocol_metrics`."""
        config = config or self.config
        e = config.eval
        n = num_agents or config.env.num_agents
        # The random starts run in env batches of at most eval.max_batch_agents agents (one batch, seeded
        # by eval.seed, unless the swarm is huge; batch k is seeded eval.seed + k), so that the env's
        # memory does not grow with episodes x N either.
        batches = {"circle": [1], "random": world_batches(episodes or e.episodes, n, e.max_batch_agents)}
        parts = {}
        for start, sizes in batches.items():
            results = []
            for k, worlds in enumerate(sizes):
                env = make_env(
                    config, num_envs=worlds, num_agents=num_agents, factory=self.env_factory, device=self.device
                )
                result = run_episodes(action_fn(e.seed + k), env, start=start, seed=e.seed + k)
                result["deterministic"] = e.deterministic
                results.append(result)
            parts[start] = combine_episode_results(results)
        return protocol_metrics(parts["circle"], parts["random"], e.confidence)

    def render_episode(
        self, path: str, num_agents: Optional[int] = None, start: str = "circle", title: Optional[str] = None
    ) -> str:
        """A picture of one evaluation episode (one world, with the ``eval.*`` seed and action mode of
        :meth:`evaluate`; by default its circle-start trajectory), drawn by ``swarm.render_episode``;
        returns the path."""
        from swarm import render_episode  # imported here so that ppo imports without the swarm package

        e = self.config.eval
        env = make_env(self.config, num_envs=1, num_agents=num_agents, factory=self.env_factory, device=self.device)
        act = self.action_fn(e.seed)
        if title is None:
            title = f"{self.config.env.task}: {env.num_agents} agents, {start} start, iteration {self.iteration}"
        return str(render_episode(env, path, act, start=start, seed=e.seed, title=title))

    # ------------------------------------------------------------------ loop
    def run(self, extend: bool = False) -> dict[str, Any]:
        """Train until ``num_iterations`` (resuming from a checkpoint if present); returns the last row.

        A complete run writes the outputs it lacks (plots of a run killed while drawing them) and
        returns. ``extend``: see :meth:`try_resume`. Locking the directory against a second process
        is the caller's part (``python -m ppo train`` and sweeps do).
        """
        c = self.config
        removed = remove_stale_temporaries(self.run_dir)
        if removed:
            self.log(
                f"removed {len(removed)} temporary file(s) of killed processes from {self.run_dir}: "
                + ", ".join(removed)
            )
        self.try_resume(extend)
        save_config(c, self.path(CONFIG))
        if self.iteration >= c.train.num_iterations or self._stopped_early():
            if c.train.plots and not all(os.path.exists(self.path(name)) for name in PLOTS):
                self.write_plots()
                self.log(f"run {self.run_dir} was complete ({self.iteration} iterations); wrote its missing plots")
            else:
                self.log(f"run {self.run_dir} is already complete ({self.iteration} iterations)")
            return self.rows[-1] if self.rows else {}
        writer = self._tensorboard()
        progress = None
        if c.train.progress:
            from tqdm import tqdm

            progress = tqdm(
                total=c.train.num_iterations, initial=self.iteration, desc="train", unit="it", dynamic_ncols=True
            )
        agent_steps_per_iteration = c.ppo.num_steps * self.num_envs * self.num_agents
        last_row: dict[str, Any] = self.rows[-1] if self.rows else {}
        try:
            while self.iteration < c.train.num_iterations:
                iteration = self.iteration + 1
                t0 = time.perf_counter()
                lr = self.learning_rate(iteration)
                for group in self.optimizer.param_groups:
                    group["lr"] = lr
                data = self.rollout(iteration)
                t_rollout = time.perf_counter() - t0
                losses = self.update(data)
                dt = time.perf_counter() - t0
                self.iteration = iteration
                self.global_step += c.ppo.num_steps * self.num_envs
                self.elapsed += dt
                row: dict[str, Any] = {
                    "iteration": iteration,
                    "global_step": self.global_step,
                    "agent_steps": self.global_step * self.num_agents,
                    "time": round(self.elapsed, 3),
                    "learning_rate": lr,
                    "agent_steps_per_s": agent_steps_per_iteration / dt,
                    "rollout_s": t_rollout,
                    "update_s": dt - t_rollout,
                }
                row.update(data["stats"])
                row.update(losses)
                stop = False
                if (c.train.eval_every and iteration % c.train.eval_every == 0) or iteration == c.train.num_iterations:
                    metrics = self.evaluate()
                    row.update({f"eval_{k}": v for k, v in metrics.items() if _is_metric(k, v)})
                    for m in c.eval.agent_counts:  # the same policy on other swarm sizes
                        other = metrics if m == self.num_agents else self.evaluate(num_agents=m)
                        row.update({f"eval_n{m}_{k}": v for k, v in other.items() if _is_metric(k, v)})
                    stop = self._should_stop(metrics)
                self.rows.append(row)
                last_row = row
                self._write_metrics()
                if writer is not None:
                    for k, v in row.items():
                        if k != "iteration" and isinstance(v, (int, float)) and math.isfinite(v):
                            writer.add_scalar(k, v, iteration)
                if stop or iteration % c.train.checkpoint_every == 0 or iteration == c.train.num_iterations:
                    self.save()
                if progress is not None:
                    progress.update(1)
                    progress.set_postfix(
                        reward=f"{row['mean_reward']:.4f}", agent_steps_s=f"{row['agent_steps_per_s']:.0f}"
                    )
                if stop:
                    self.log(
                        f"stopping: {c.train.stop_metric} reached {c.train.stop_threshold} at iteration {iteration}"
                    )
                    break
        finally:
            if progress is not None:
                progress.close()
            if writer is not None:
                writer.close()
        if c.train.plots:
            self.write_plots()
        return last_row

    def _stopped_early(self) -> bool:
        """Whether the resumed run's last iteration met ``train.stop_metric`` (it stopped there)."""
        last = self.rows[-1] if self.rows else {}
        metric = f"eval_{self.config.train.stop_metric}"
        return (
            bool(self.config.train.stop_metric)
            and metric in last
            and self._should_stop({self.config.train.stop_metric: last[metric]})
        )

    def _should_stop(self, metrics: dict[str, Any]) -> bool:
        t = self.config.train
        if not t.stop_metric:
            return False
        if t.stop_metric not in metrics:
            raise ConfigError(
                f"train.stop_metric: {t.stop_metric!r} is not an evaluation metric; "
                f"metrics are {sorted(k for k, v in metrics.items() if isinstance(v, float))}"
            )
        value = metrics[t.stop_metric]
        return value <= t.stop_threshold if t.stop_below else value >= t.stop_threshold

    def _tensorboard(self) -> Any:
        if not self.config.train.tensorboard:
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is optional
            return None
        # purge_step: TensorBoard drops the events at and after it that an earlier, killed session wrote
        # (after the checkpoint resumed from, or before the first checkpoint: then from step 1).
        return SummaryWriter(log_dir=self.path("tensorboard"), purge_step=self.iteration + 1)

    def _write_metrics(self) -> None:
        keys: list[str] = []
        for row in self.rows:
            keys += [k for k in row if k not in keys]
        buffer = io.StringIO()
        w = csv.DictWriter(buffer, fieldnames=keys)
        w.writeheader()
        for row in self.rows:
            w.writerow(row)
        atomic_write_text(self.path(METRICS), buffer.getvalue())

    def write_plots(self) -> None:
        """``learning_curve.png`` from the metrics, ``eval_episode.png`` of one evaluation episode."""
        from .plots import plot_learning_curve

        curve, episode = (self.path(name) for name in PLOTS)
        plot_learning_curve(self.rows, curve)
        self.render_episode(episode)


def _is_metric(key: str, value: Any) -> bool:
    """Whether an evaluation result entry is a metrics.csv column (``confidence`` is a setting)."""
    return isinstance(value, float) and key != "confidence"


def _read_csv(path: str) -> tuple[list[dict[str, Any]], str]:
    """The rows of a metrics CSV (numbers parsed) and what is wrong with the file ('' when nothing):
    missing, not a CSV, or rows cut short (those are left out)."""
    if not os.path.exists(path):
        return [], "is missing"
    rows, cut = [], 0
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            for raw in reader:
                if None in raw or None in raw.values() or "iteration" not in raw:  # fewer or more fields
                    cut += 1
                    continue
                row: dict[str, Any] = {}
                for k, v in raw.items():
                    if v == "":
                        continue
                    try:
                        number = float(v)
                        row[k] = int(number) if k in ("iteration", "global_step", "agent_steps") else number
                    except ValueError:
                        row[k] = v
                if not isinstance(row.get("iteration"), int):
                    cut += 1
                    continue
                rows.append(row)
    except (csv.Error, UnicodeDecodeError) as e:
        return rows, f"is damaged ({e})"
    return rows, f"has {cut} row(s) cut short" if cut else ""


def _ranges(numbers: list[int]) -> str:
    """Sorted ints as ranges: ``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    runs: list[list[int]] = []
    for n in numbers:
        if runs and runs[-1][-1] == n - 1:
            runs[-1].append(n)
        else:
            runs.append([n])
    return ", ".join(str(r[0]) if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in runs)


def train(config: Config, run_dir: str, env_factory: Optional[EnvFactory] = None) -> dict[str, Any]:
    """Train (or resume) a run in ``run_dir``; returns the metrics of the last iteration."""
    return Trainer(config, run_dir, env_factory=env_factory).run()


def load_run(run_dir: str, env_factory: Optional[EnvFactory] = None, device: Optional[str] = None) -> Trainer:
    """A :class:`Trainer` with the latest checkpoint of ``run_dir`` loaded (for evaluation).

    ``device`` (cpu | cuda | auto) replaces the run's ``train.device``: a run trained on CUDA
    evaluates on a machine without one with ``device="cpu"``.
    """
    path = os.path.join(run_dir, CHECKPOINT)
    try:
        # on the CPU: the device to load onto comes from the config inside; the previous checkpoint
        # (with a warning) when this one is damaged
        state, _ = read_checkpoint(path)
    except FileNotFoundError:
        raise CheckpointError(
            f"{path}: no checkpoint (train first: python -m ppo train TASK --out {run_dir})"
        ) from None
    config = Config.from_dict(state["config"])
    if device is not None:
        config.train.device = device  # validated like any option
        config.env.options.pop("device", None)  # derived from train.device (see resolve_device)
    trainer = Trainer(config, run_dir, env_factory=env_factory)
    trainer.load_state_dict(state)
    return trainer
