"""ppo: PPO with a multi-hop GNN actor-critic for the ``swarm`` tasks (thesis chapters 4 and 6).

Read top to bottom like CleanRL:

- :mod:`ppo.config`: every option, its default and its check (TOML in and out, ``--set`` overrides);
- :mod:`ppo.policy`: the GNN actor-critic built from ``graphblocks`` blocks;
- :mod:`ppo.normalization`: running mean/std of observation features, reward scaling;
- :mod:`ppo.algorithm`: rollout graph storage, GAE, the clipped PPO loss;
- :mod:`ppo.trust_region`: Trust Region Layers, the alternative loss (``algo.name = "trl"``);
- :mod:`ppo.train`: the training loop, checkpoints and resume;
- :mod:`ppo.teams`: teams with their own policies (``[teams]``, :mod:`ppo.team_config`), pitting saved policies;
- :mod:`ppo.errors`: the errors (bad input is a ``graphblocks.InputError``);
- :mod:`ppo.evaluate`: the evaluation protocol; :mod:`ppo.statistics`: success-rate intervals, IQM and
  bootstrap intervals over runs; :mod:`ppo.plots`: PNGs; :mod:`ppo.cli`: ``python -m ppo``;
- :mod:`ppo.sweeps`: grids of runs (specs, backends, summaries, plots); :mod:`ppo.locks`: run-directory locks.
"""

from .algorithm import GraphStore, compute_gae, normalize_advantages, ppo_loss
from .config import (
    AlgoConfig,
    Config,
    EnvConfig,
    EvalConfig,
    PolicyConfig,
    PPOConfig,
    TrainConfig,
    apply_overrides,
    config_to_toml,
    load_config,
    make_config,
    save_config,
)
from .errors import CheckpointError, ConfigError, NonFiniteError, RunLockedError, StatisticsError
from .evaluate import evaluate_policy, policy_action_fn, run_episodes
from .normalization import GraphNormalizer, RewardScaler, RunningMeanStd
from .policy import GNNActorCritic
from .team_config import TeamConfig
from .teams import TeamTrainer, pit, team_action_fn
from .train import Trainer, load_run  # the function ppo.train.train stays in its module

__all__ = [
    "AlgoConfig",
    "CheckpointError",
    "Config",
    "ConfigError",
    "EnvConfig",
    "EvalConfig",
    "GNNActorCritic",
    "GraphNormalizer",
    "GraphStore",
    "NonFiniteError",
    "PPOConfig",
    "PolicyConfig",
    "RewardScaler",
    "RunLockedError",
    "RunningMeanStd",
    "StatisticsError",
    "TeamConfig",
    "TeamTrainer",
    "TrainConfig",
    "Trainer",
    "apply_overrides",
    "compute_gae",
    "config_to_toml",
    "evaluate_policy",
    "load_config",
    "load_run",
    "make_config",
    "normalize_advantages",
    "pit",
    "policy_action_fn",
    "ppo_loss",
    "run_episodes",
    "save_config",
    "team_action_fn",
]
