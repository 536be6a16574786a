"""Configuration: attrs classes, TOML load/save, ``--set key=value`` overrides, validation.

A :class:`Config` has six sections, each an attrs class; every field carries its documentation
(``metadata["doc"]``) and is validated on construction. Errors raise :class:`ConfigError`
(a ``ValueError``) naming the dotted key, e.g. ``ppo.clip_coef: expected a number > 0, got -1``.

- ``Config.from_dict(d)`` / ``load_config(path)``: unknown keys, wrong types and out-of-range
  values are errors; ints are accepted where a float is expected (never bools for numbers).
- ``save_config(config, path)`` / ``config_to_toml(config)``: a small TOML writer for the
  nested scalar tables used here (no third-party writer needed), with each option's doc as a comment.
- ``apply_overrides(d, ["ppo.learning_rate=1e-3", "env.task=pursuit"])``: values are parsed as
  TOML values (``1e-3``, ``true``, ``[16, 16]``, ``"text"``); a bare word is taken as a string.

``python -m ppo defaults`` prints every option with its default and documentation.
"""

from __future__ import annotations

import json
import math
import tomllib
import warnings
from typing import Any, Iterable, Mapping, Optional, Sequence

import attrs

from .checkpoint import atomic_write_text
from .errors import ConfigError

__all__ = [
    "AlgoConfig",
    "Config",
    "ConfigError",
    "EnvConfig",
    "EvalConfig",
    "PPOConfig",
    "PolicyConfig",
    "TrainConfig",
    "apply_overrides",
    "config_diff",
    "config_to_toml",
    "describe_config",
    "load_config",
    "make_config",
    "save_config",
]


# ----------------------------------------------------------------------------- field helper

_TYPE_NAMES = {
    bool: "a bool",
    int: "an int",
    float: "a number",
    str: "a string",
    list: "a list of ints",
    dict: "a table",
}


def _check_value(key: str, kind: type, value: Any, meta: Mapping[str, Any]) -> Any:
    """Type- and range-check one value; returns it normalized (int -> float for floats, list -> tuple)."""
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected a bool (true/false), got {value!r}")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an int, got {value!r}")
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):  # inf passes every bound check below and then trains nothing
            raise ConfigError(f"{key}: expected a finite number, got {value}")
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
    elif kind is list:
        if not isinstance(value, (list, tuple)) or any(isinstance(v, bool) or not isinstance(v, int) for v in value):
            raise ConfigError(f"{key}: expected a list of ints, got {value!r}")
        if any(v <= 0 for v in value):
            raise ConfigError(f"{key}: expected positive ints, got {list(value)!r}")
        value = tuple(value)
    elif kind is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a table of options, got {value!r}")
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(f"{key}: expected string keys, got {k!r}")
            if not isinstance(v, (bool, int, float, str)) and not (
                isinstance(v, (list, tuple)) and all(isinstance(x, (bool, int, float, str)) for x in v)
            ):
                raise ConfigError(f"{key}.{k}: expected a scalar or a list of scalars, got {v!r}")
        value = dict(value)
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{key}: expected one of {list(choices)}, got {value!r}")
    for bound, op, text in (
        ("ge", lambda a, b: a >= b, ">="),
        ("gt", lambda a, b: a > b, ">"),
        ("le", lambda a, b: a <= b, "<="),
        ("lt", lambda a, b: a < b, "<"),
    ):
        if bound in meta and not op(value, meta[bound]):
            raise ConfigError(f"{key}: expected a value {text} {meta[bound]}, got {value!r}")
    return value


def opt(default: Any, doc: str, *, kind: Optional[type] = None, **checks: Any) -> Any:
    """An attrs field with documentation and checks (``choices``, ``ge``, ``gt``, ``le``, ``lt``)."""
    kind = kind or type(default)
    meta = {"doc": doc, "kind": kind, **checks}

    def validator(inst: Any, attribute: attrs.Attribute, value: Any) -> None:
        _check_value(f"{inst.SECTION}.{attribute.name}", kind, value, meta)

    def converter(value: Any) -> Any:
        # Normalize what is safe to normalize; the validator reports everything else.
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if kind is list and isinstance(value, list):
            return tuple(value)
        if kind is dict and isinstance(value, Mapping):
            return dict(value)
        return value

    if kind is dict:
        return attrs.field(factory=lambda: dict(default), validator=validator, converter=converter, metadata=meta)
    return attrs.field(default=default, validator=validator, converter=converter, metadata=meta)


# ----------------------------------------------------------------------------- sections


@attrs.define
class EnvConfig:
    """The swarm environment used for training (``swarm.make(task, num_envs, num_agents, **options)``)."""

    SECTION = "env"
    task: str = opt("rendezvous", "swarm task name", choices=("rendezvous", "dispersion", "pursuit", "box_clustering"))
    num_envs: int = opt(64, "parallel worlds (B) per rollout", ge=1)
    num_agents: int = opt(10, "agents (N) per world during training", ge=1)
    options: dict = opt({}, "extra keyword arguments of swarm.make (world size, episode length, ...)", kind=dict)


@attrs.define
class PolicyConfig:
    """The GNN actor-critic (see :mod:`ppo.policy`)."""

    SECTION = "policy"
    latent_size: int = opt(16, "width of the latent node/edge/global features", ge=1)
    num_hops: int = opt(2, "message-passing hops (GraphNetwork blocks); 0 = encoded node features only", ge=0)
    residual: bool = opt(True, "add each hop's input to its output")
    reducer: str = opt(
        "mean",
        "aggregation of messages inside the GNN; attention: a learned softmax weighting of each node's "
        "incoming messages (one logit layer per hop, zero at the start: a mean until trained)",
        choices=("sum", "mean", "max", "min", "attention"),
    )
    type_combine: str = opt(
        "concat", "hetero graphs: how per-type aggregates are combined", choices=("concat", "sum", "mean", "max", "min")
    )
    message: str = opt(
        "mlp",
        "message function of each hop: 'mlp' = GraphNetwork (an edge MLP on [edge, receiver, sender] of every "
        "edge, then the node MLP); 'linear' = GraphConv (messages linear in sender and edge features, "
        "aggregated, then the node MLP: no per-edge model, O(N) on fully connected worlds; homogeneous "
        "graphs, reducer sum or mean; docs/ppo.md, The policy); 'linear_edge_mlp' = 'linear' with the edges "
        "encoded once per forward pass by an MLP of their own features (one hidden layer, tanh)",
        choices=("mlp", "linear", "linear_edge_mlp"),
    )
    share_gnn: bool = opt(False, "actor and critic share the encoder + GNN (False: each has its own)")
    actor_hidden_sizes: list = opt((16,), "hidden layers of the actor head MLP (tanh)", kind=list)
    critic_hidden_sizes: list = opt((16,), "hidden layers of the critic head MLP (tanh)", kind=list)
    value_mode: str = opt(
        "mean",
        "'node': one value per agent; mean|min|max: one value per world aggregated over agent nodes",
        choices=("node", "mean", "min", "max"),
    )
    log_std_init: float = opt(0.0, "initial log std of the state-independent Gaussian", ge=-10.0, le=5.0)
    compile: bool = opt(
        False,
        "torch.compile the GNN trunks (encoder + hops) of actor and critic: about 1.3x "
        "faster iterations on this project's CPU after a compile of 5-12 s (3 min on a cold cache); "
        "deterministic, but rounds differently from eager (docs/ppo.md, Devices)",
    )

    def __attrs_post_init__(self) -> None:
        if self.message != "mlp" and self.reducer not in ("sum", "mean"):
            raise ConfigError(
                f"policy.message: {self.message!r} needs policy.reducer 'sum' or 'mean' (a linear message commutes "
                f"only with those), got policy.reducer = {self.reducer!r}"
            )


@attrs.define
class PPOConfig:
    """PPO hyperparameters and code-level details (CleanRL / Engstrom et al. defaults where sensible)."""

    SECTION = "ppo"
    num_steps: int = opt(24, "environment steps per world per iteration (rollout length T)", ge=1)
    gamma: float = opt(0.99, "discount factor", ge=0.0, le=1.0)
    gae_lambda: float = opt(0.95, "GAE lambda", ge=0.0, le=1.0)
    learning_rate: float = opt(3e-4, "Adam learning rate at the start", gt=0.0)
    anneal_lr: bool = opt(True, "anneal the learning rate linearly to 0 over num_iterations")
    adam_eps: float = opt(1e-5, "Adam epsilon", gt=0.0)
    update_epochs: int = opt(10, "passes over the rollout per iteration", ge=1)
    num_minibatches: int = opt(32, "minibatches per epoch (of whole graphs: world x time step)", ge=1)
    max_minibatch_agents: int = opt(
        16384,
        "the most agent-samples (graph nodes of the agents) in one minibatch: where T*B/num_minibatches "
        "graphs would hold more, the minibatches are smaller and more (at least one graph each), so the "
        "update's memory does not grow with N (the PoC's 384 graphs of 10 agents are far below it; "
        "0: no limit)",
        ge=0,
    )
    clip_coef: float = opt(0.2, "surrogate clipping coefficient epsilon", gt=0.0)
    clip_vloss: bool = opt(True, "clip the value loss around the old values (by clip_coef)")
    vf_coef: float = opt(0.5, "value loss coefficient", ge=0.0)
    ent_coef: float = opt(0.0, "entropy bonus coefficient", ge=0.0)
    max_grad_norm: float = opt(0.5, "global gradient-norm clip (<= 0: off)")
    norm_adv: bool = opt(True, "normalize advantages per minibatch")
    target_kl: float = opt(0.0, "stop the epoch loop early when the approx. KL exceeds this (0: off)", ge=0.0)
    normalize_obs: bool = opt(True, "running mean/std normalization of node/edge/global features")
    obs_clip: float = opt(10.0, "clip normalized features to +-obs_clip", gt=0.0)
    normalize_reward: bool = opt(True, "divide rewards by the running std of the discounted return")
    reward_clip: float = opt(10.0, "clip scaled rewards to +-reward_clip", gt=0.0)
    normalize_value: bool = opt(
        False,
        "the critic learns the returns normalized by their running mean and std "
        "(MAPPO's value normalization); its outputs are de-normalized for GAE",
    )
    norm_epsilon: float = opt(1e-8, "epsilon under the square root of the normalizers", gt=0.0)
    agent_rewards: bool = opt(
        False,
        "GAE on the env's per-agent rewards info['agent_reward'] [B, N] instead of the shared world reward "
        "(box_clustering with env.options.agent_rewards = true: difference rewards); needs "
        "policy.value_mode = 'node'; the logged returns stay the shared reward's",
    )


@attrs.define
class AlgoConfig:
    """The policy update: PPO's clipped surrogate, or Trust Region Layers (:mod:`ppo.trust_region`)."""

    SECTION = "algo"
    name: str = opt(
        "ppo",
        "ppo: clipped surrogate; trl: Trust Region Layers (Otto et al. 2021), the unclipped surrogate of the "
        "policy projected onto a trust region around the rollout's policy (the other options of [algo])",
        choices=("ppo", "trl"),
    )
    projection: str = opt(
        "w2",
        "trl: the trust region's distance: kl, w2 (Wasserstein-2, old-precision scaled) or frob (Frobenius)",
        choices=("kl", "w2", "frob"),
    )
    mean_bound: float = opt(0.03, "trl: bound of the mean part of the distance, per agent and state", gt=0.0)
    cov_bound: float = opt(0.001, "trl: bound of the covariance part of the distance", gt=0.0)
    trust_region_coef: float = opt(
        1.0, "trl: weight of the regression loss of the policy's mean toward its projection", ge=0.0
    )
    entropy_schedule: str = opt(
        "none",
        "trl: entropy control, a lower bound on the projected policy's entropy falling from the initial entropy "
        "to entropy_target over num_iterations: none | linear | exp",
        choices=("none", "linear", "exp"),
    )
    entropy_target: float = opt(
        0.0, "trl: final entropy bound per action dimension (0: std exp(-1.42) = 0.24)", ge=-10.0, le=10.0
    )
    entropy_temperature: float = opt(
        0.5, "trl: base of the exp schedule, bound = target + (H_0 - target) * temperature^(10 t / T)", gt=0.0, le=1.0
    )


@attrs.define
class TrainConfig:
    """Run control: length, seeding, checkpoints, threads."""

    SECTION = "train"
    seed: int = opt(1, "seed of torch and of the environment resets", ge=0)
    num_iterations: int = opt(300, "PPO iterations (rollout + update)", ge=1)
    checkpoint_every: int = opt(10, "write a checkpoint every K iterations (and at the end)", ge=1)
    eval_every: int = opt(10, "run the evaluation protocol (eval.*) every K iterations; 0 = only at the end", ge=0)
    num_threads: int = opt(0, "torch.set_num_threads (0: leave torch's default)", ge=0)
    device: str = opt(
        "cpu",
        "device of the env, rollout buffers, normalizers, policy, updates and evaluations: "
        "cpu | cuda | auto (cuda if available, else cpu); the env's device is derived from it "
        "(env.options.device may only repeat it)",
        choices=("cpu", "cuda", "auto"),
    )
    reset_each_iteration: bool = opt(
        True,
        "reset all worlds (seeded by seed and iteration) at the start of "
        "each rollout; needs num_steps to be a multiple of the episode length. "
        "False: episodes run across iterations and the env state is checkpointed",
    )
    start: str = opt(
        "random", "start formation of the training episodes (every reset and autoreset)", choices=("circle", "random")
    )
    stop_metric: str = opt(
        "", "evaluation metric that stops training early ('' = never), e.g. final_mean_pairwise_distance"
    )
    stop_threshold: float = opt(0.02, "stop when stop_metric is <= (stop_below) or >= this value")
    stop_below: bool = opt(True, "stop when the metric falls to the threshold (False: rises to it)")
    tensorboard: bool = opt(True, "write TensorBoard event files when tensorboard is installed")
    progress: bool = opt(True, "show a tqdm progress bar")
    plots: bool = opt(True, "write learning-curve and evaluation-episode PNGs at the end")


@attrs.define
class EvalConfig:
    """The evaluation protocol (periodic during training, ``python -m ppo evaluate``, sweeps): the
    circle-start trajectory and a fixed seeded set of random-start episodes (docs/ppo.md, "Evaluation")."""

    SECTION = "eval"
    episodes: int = opt(
        64,
        "random-start evaluation episodes (run as parallel worlds; the success rate and its interval come "
        "from them; report numbers with >= 64); the circle start is always one trajectory",
        ge=1,
    )
    deterministic: bool = opt(True, "act with the Gaussian mean (False: sample)")
    seed: int = opt(
        12345,
        "seed of the random evaluation starts, independent of train.seed: every run and every evaluation "
        "sees the same starts",
        ge=0,
    )
    max_batch_agents: int = opt(
        16384,
        "evaluations step and act on at most this many agents at once (whole worlds, at least one): "
        "the random starts run in env batches (batch k seeded eval.seed + k; one batch unless "
        "episodes x N exceeds it) and the policy's forward pass in chunks, so memory does not grow "
        "with episodes x N (0: all worlds at once)",
        ge=0,
    )
    confidence: float = opt(
        0.95, "level of the success-rate interval (Wilson score) and of bootstrap intervals", gt=0.0, lt=1.0
    )
    agent_counts: list = opt(
        (),
        "also evaluate on these agent counts at every evaluation, logged as "
        "eval_n<M>_<metric> (thesis 6.2: train on 5, evaluate on 20)",
        kind=list,
    )


#: Keys that older versions wrote into config.toml files, dropped on reading with a warning.
_RETIRED_KEYS = {
    "eval.start": "every evaluation now runs the circle-start trajectory and the random-start set",
}

_SECTIONS = {
    "env": EnvConfig,
    "policy": PolicyConfig,
    "ppo": PPOConfig,
    "algo": AlgoConfig,
    "train": TrainConfig,
    "eval": EvalConfig,
}


@attrs.define
class Config:
    """The whole configuration; sections ``env``, ``policy``, ``ppo``, ``algo``, ``train``, ``eval``."""

    env: EnvConfig = attrs.field(factory=EnvConfig)
    policy: PolicyConfig = attrs.field(factory=PolicyConfig)
    ppo: PPOConfig = attrs.field(factory=PPOConfig)
    algo: AlgoConfig = attrs.field(factory=AlgoConfig)
    train: TrainConfig = attrs.field(factory=TrainConfig)
    eval: EvalConfig = attrs.field(factory=EvalConfig)
    #: ``{name: ppo.team_config.TeamConfig}``: several teams with their own policies (``[teams.<name>]``,
    #: :mod:`ppo.team_config`); empty: one policy for the agents.
    teams: dict = attrs.field(factory=dict)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Config:
        """Build from nested dicts (a parsed TOML file); missing keys take their defaults."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"config: expected a table, got {data!r}")
        unknown = sorted(set(data) - set(_SECTIONS) - {"teams"})
        if unknown:
            raise ConfigError(f"{unknown[0]}: unknown section (sections are {list(_SECTIONS)})")
        sections = {}
        for name, section_cls in _SECTIONS.items():
            values = data.get(name, {})
            if not isinstance(values, Mapping):
                raise ConfigError(f"{name}: expected a table, got {values!r}")
            fields = {f.name: f for f in attrs.fields(section_cls)}
            values = _without_retired_keys(name, values)
            for key in values:
                if key not in fields:
                    raise ConfigError(f"{name}.{key}: unknown key (keys of [{name}] are {list(fields)})")
            sections[name] = section_cls(**dict(values))
        config = cls(**sections)
        if data.get("teams"):
            from .team_config import parse_teams

            config.teams = parse_teams(data["teams"], config.policy, config.ppo)
        return config

    def to_dict(self) -> dict:
        """Nested plain dicts (tuples as lists), the inverse of :meth:`from_dict`."""

        def plain(v: Any) -> Any:
            if isinstance(v, tuple):
                return list(v)
            if isinstance(v, dict):
                return {k: plain(x) for k, x in v.items()}
            return v

        out = {
            name: {f.name: plain(getattr(getattr(self, name), f.name)) for f in attrs.fields(type(getattr(self, name)))}
            for name in _SECTIONS
        }
        if self.teams:  # no teams: the dict of a single-team config, as before teams existed
            from .team_config import teams_to_dict

            out["teams"] = teams_to_dict(self.teams)
        return out


def _without_retired_keys(section: str, values: Mapping[str, Any]) -> Mapping[str, Any]:
    """``values`` without the :data:`_RETIRED_KEYS` of ``section``, each dropped with a warning."""
    retired = [k for k in values if f"{section}.{k}" in _RETIRED_KEYS]
    for key in retired:
        warnings.warn(
            f"{section}.{key}: no longer an option, ignored ({_RETIRED_KEYS[f'{section}.{key}']})", stacklevel=3
        )
    return {k: v for k, v in values.items() if k not in retired} if retired else values


# ----------------------------------------------------------------------------- presets

#: Per-task defaults on top of the class defaults (which follow CleanRL / Engstrom et al.).
#: The rendezvous preset is the thesis' proof of concept (section 6.1): 10 agents, 24 steps, torus
#: world of size 12, no culling, 2 hops, latent 16; its settings are tuned for time-to-solve on a CPU
#: (docs/ppo.md, "Speed"): value normalization (the critic learns standardized returns: it explained
#: nothing for the first dozen iterations without it), one GNN shared by actor and critic (half the GNN
#: work), 2 epochs of 4 minibatches (384 graphs each) at lr 1e-3 annealed over 120 iterations, no value
#: clipping (it held the critic back: a clipped value moves at most clip_coef per iteration), and an
#: evaluation every 2 iterations that stops the run once >= 90 % of the evaluation protocol's 64 random
#: starts are solved (final mean pairwise distance <= 0.02 W). It used to stop once the circle-start
#: trajectory was solved, which left policies that solved 0-6 % of random starts (docs/ppo.md). The
#: thesis reproduction's settings (separate GNNs, 4 x 4, no value normalization, no early stop) are
#: experiments/configs/rendezvous-thesis.toml.
TASK_PRESETS: dict[str, dict] = {
    "rendezvous": {
        "env": {"num_agents": 10, "options": {"world_size": 12.0, "max_steps": 24, "torus": True}},
        "policy": {"share_gnn": True},
        "ppo": {
            "num_steps": 24,
            "update_epochs": 2,
            "num_minibatches": 4,
            "learning_rate": 1e-3,
            "clip_vloss": False,
            "normalize_value": True,
        },
        "train": {
            "num_iterations": 120,
            "eval_every": 2,
            "stop_metric": "random_solved_rate",
            "stop_below": False,
            "stop_threshold": 0.9,
        },
    },
    "dispersion": {
        "env": {"num_agents": 10, "options": {"world_size": 12.0, "max_steps": 24, "torus": True}},
        "ppo": {"num_steps": 24, "update_epochs": 4, "num_minibatches": 4, "learning_rate": 1e-3, "clip_vloss": False},
    },
    "pursuit": {
        # Single-evader pursuit, voronoi evader at 2x the agents' speed (the env defaults, as
        # ma_envs). The task is scale-free (speed, catch radius and distances are fractions of W, the
        # voronoi grid is fixed), so W = 100 is kept; the episode length in steps is what costs time.
        # Reward: the thesis formula's mean agent-evader distance (distance_penalty = "mean") so that
        # every agent, not only the nearest, is pulled toward the evader; obs_velocity shows the
        # evader's (and the agents' own) last velocity. All penalties are negative and a catch ends
        # the episode, so catching early always pays. See docs/ppo.md, "Pursuit".
        # Measured changes from the first preset (random training starts, 16 worlds x 200 steps,
        # episodes across iterations, log_std_init 0), which caught nothing in 2 M agent-steps:
        # - train.start = "circle": train from the fixed start that is evaluated. From random starts
        #   even the scripted chase catches the 2x evader in only 16 % of 200-step episodes and a
        #   random policy never, so the catch (the terminal reward) was never seen in training.
        # - max_steps = 64 with one episode per rollout (num_steps = 64, reset_each_iteration):
        #   chase catches from the circle in 22 steps, noisy chase (std 0.6) in 33; 64 steps leave
        #   room and 32 worlds give 2048 graphs per iteration at 3.2 s per iteration on one core.
        # - log_std_init = -1 (std 0.37): with std 1 on actions clipped to [-1, 1] even the chase
        #   policy catches only 62 % from the circle (42 steps) and the noise breaks the symmetry
        #   that keeps the voronoi evader at the centre; with std 0.37 noisy chase still catches 100 %.
        "env": {
            "num_agents": 10,
            "num_envs": 32,
            "options": {"max_steps": 64, "distance_penalty": "mean", "obs_velocity": True},
        },
        "policy": {"log_std_init": -1.0},
        "ppo": {"num_steps": 64, "update_epochs": 4, "num_minibatches": 8, "learning_rate": 1e-3, "clip_vloss": False},
        "train": {"start": "circle", "reset_each_iteration": True, "num_iterations": 100},
    },
    "box_clustering": {
        # Box clustering (Ruede et al. 2021; thesis 7.2): 10 agents push 6 boxes of 2 clusters (the env
        # defaults: W = 12, box radius 0.04 W) in 100-step episodes (the herd baseline clusters random
        # starts in 35-51 steps), one episode per rollout from random starts (the evaluated starts).
        # Heterogeneous graphs (agent and box nodes; the policy acts on the agent nodes); obs_velocity
        # shows each box's last push. Shared GNN, value normalization and low initial action noise as
        # the rendezvous and pursuit presets. See docs/ppo.md, "Box clustering".
        "env": {"num_agents": 10, "num_envs": 16, "options": {"max_steps": 100, "obs_velocity": True}},
        "policy": {"share_gnn": True, "log_std_init": -1.0},
        "ppo": {
            "num_steps": 100,
            "update_epochs": 2,
            "num_minibatches": 4,
            "learning_rate": 1e-3,
            "clip_vloss": False,
            "normalize_value": True,
        },
        "train": {"start": "random", "reset_each_iteration": True, "num_iterations": 100, "eval_every": 10},
    },
}


def _deep_update(base: dict, update: Mapping) -> dict:
    out = dict(base)
    for k, v in update.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) and k != "options":
            out[k] = _deep_update(out[k], v)
        else:
            out[k] = v
    return out


def make_config(task: Optional[str] = None, path: Optional[str] = None, overrides: Sequence[str] = ()) -> Config:
    """Defaults, then the task preset, then a TOML file, then ``--set`` overrides (later wins).

    ``env.options`` is replaced whole by a file or preset that sets it, but ``--set
    env.options.world_size=20`` changes one option.
    """
    data: dict = {}
    if task is not None:
        if task not in TASK_PRESETS:
            raise ConfigError(f"env.task: expected one of {list(TASK_PRESETS)}, got {task!r}")
        data = _deep_update(data, TASK_PRESETS[task])
        data = _deep_update(data, {"env": {"task": task}})
    if path is not None:
        file_data = _read_toml(path)
        file_env = file_data.get("env")
        if task is not None and isinstance(file_env, Mapping) and file_env.get("task", task) != task:
            raise ConfigError(f"env.task: the command line says {task!r} but {path} says {file_data['env']['task']!r}")
        data = _deep_update(data, file_data)
    data = apply_overrides(data, overrides)
    if task is not None and isinstance(data.get("env"), Mapping) and data["env"].get("task", task) != task:
        raise ConfigError(
            f"env.task: the command line says {task!r} but --set env.task={data['env']['task']!r}; "
            "give the task once, as the command's TASK"
        )
    return Config.from_dict(data)


# ----------------------------------------------------------------------------- TOML


def _read_toml(path: str) -> dict:
    """The parsed TOML file; a ConfigError naming the file when it cannot be read or parsed."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a UTF-8 text file (TOML is UTF-8): {e.reason} at byte {e.start}") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, expected a TOML file") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read: {e.strerror}") from None


def load_config(path: str) -> Config:
    """Read a TOML file written by :func:`save_config` (or by hand)."""
    return Config.from_dict(_read_toml(path))


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() and key.isascii() else json.dumps(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # JSON string escapes are valid TOML basic strings
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ConfigError(f"TOML writer: cannot write {value!r} of type {type(value).__name__}")


def config_to_toml(config: Config, comments: bool = True) -> str:
    """The config as TOML text, one table per section, each option's doc as a comment above it."""
    lines: list[str] = []
    for name, section_cls in _SECTIONS.items():
        section = getattr(config, name)
        nested: list[tuple[str, dict]] = []
        lines.append(f"[{name}]")
        for f in attrs.fields(section_cls):
            value = getattr(section, f.name)
            if isinstance(value, dict):
                nested.append((f.name, value))
                continue
            if comments:
                lines.append(f"# {f.metadata['doc']} (default: {_toml_value(f.default)})")
            lines.append(f"{_toml_key(f.name)} = {_toml_value(value)}")
        for key, table in nested:
            doc = attrs.fields_dict(section_cls)[key].metadata["doc"]
            lines.append("")
            if comments:
                lines.append(f"# {doc}")
            lines.append(f"[{name}.{_toml_key(key)}]")
            for k, v in table.items():
                lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        lines.append("")
    if config.teams:
        from .team_config import team_sections

        for table_name, table in team_sections(config.teams):
            lines.append(f"[{table_name}]")
            lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items())
            lines.append("")
    return "\n".join(lines)


def save_config(config: Config, path: str) -> None:
    """Write the config as TOML (atomically)."""
    atomic_write_text(path, config_to_toml(config))


# ----------------------------------------------------------------------------- overrides


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string


def apply_overrides(data: Mapping[str, Any], overrides: Iterable[str]) -> dict:
    """Apply ``key=value`` overrides (dotted keys) to nested dicts; returns a new dict."""
    out = _deep_update({}, data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value, e.g. ppo.learning_rate=1e-3")
        key, text = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if len(parts) < 2 or not all(parts):
            raise ConfigError(f"{key}: expected a dotted key section.name, e.g. ppo.learning_rate")
        if parts[0] not in _SECTIONS and parts[0] != "teams":
            raise ConfigError(f"{key}: unknown section {parts[0]!r} (sections are {list(_SECTIONS)} and teams)")
        if len(parts) > 2 and parts[1] != "options" and parts[0] != "teams":
            raise ConfigError(f"{key}: only env.options takes deeper keys (and teams.<name>.<policy|ppo|scripted>)")
        node = out
        for p in parts[:-1]:
            child = node.get(p)
            node[p] = dict(child) if isinstance(child, Mapping) else {}
            node = node[p]
        node[parts[-1]] = _parse_value(text.strip())
    return out


def config_diff(a: Config, b: Config) -> list[str]:
    """Dotted keys whose values differ between two configs."""
    da, db = a.to_dict(), b.to_dict()
    keys = []
    for section in _SECTIONS:
        for k in sorted(set(da[section]) | set(db[section])):
            if da[section].get(k) != db[section].get(k):
                keys.append(f"{section}.{k}")
    ta, tb = da.get("teams", {}), db.get("teams", {})
    for name in sorted(set(ta) | set(tb)):
        a_team, b_team = ta.get(name, {}), tb.get(name, {})
        for k in sorted(set(a_team) | set(b_team)):
            if a_team.get(k) != b_team.get(k):
                keys.append(f"teams.{name}.{k}")
    return keys


def describe_config(config: Optional[Config] = None) -> str:
    """Every option with its default and documentation, as commented TOML."""
    return config_to_toml(config or Config(), comments=True)
