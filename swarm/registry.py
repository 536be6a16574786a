"""Building environments by name: :func:`make`, :data:`ENVS`.

``make(name, num_envs, num_agents, **options)`` looks ``name`` up in :data:`ENVS`, builds that task's
attrs config class from the options (:mod:`swarm.config`) and returns the env. Unknown names and
unknown options raise :class:`swarm.ConfigError` listing the valid ones; invalid values raise it
naming the option and the allowed values.
"""

from __future__ import annotations

from typing import Any

import attrs

from .boxes import BoxClusteringEnv
from .config import build_config
from .env import SwarmEnv
from .errors import ConfigError
from .pursuit import PursuitEnv
from .tasks import DispersionEnv, RendezvousEnv

__all__ = ["ENVS", "GYM_IDS", "make", "register_gym_envs"]

#: Registered environments: name -> env class (its ``config_class`` holds the options).
ENVS: dict[str, type[SwarmEnv]] = {
    "rendezvous": RendezvousEnv,
    "dispersion": DispersionEnv,
    "pursuit": PursuitEnv,
    "box_clustering": BoxClusteringEnv,
}


#: gymnasium ids registered on ``import swarm``: id -> keyword arguments of :class:`swarm.SwarmGymEnv`.
GYM_IDS: dict[str, dict[str, Any]] = {
    "swarm/Rendezvous-v0": {"task": "rendezvous", "num_agents": 10},
    "swarm/Dispersion-v0": {"task": "dispersion", "num_agents": 10},
    "swarm/Pursuit-v0": {"task": "pursuit", "num_agents": 10},
    "swarm/MultiPursuit-v0": {"task": "pursuit", "num_agents": 50, "num_evaders": 5},
    "swarm/BoxClustering-v0": {"task": "box_clustering", "num_agents": 10},
}


def register_gym_envs() -> bool:
    """Register :data:`GYM_IDS` with gymnasium (entry point ``"swarm.gym_env:SwarmGymEnv"``; idempotent).

    Runs on ``import swarm``; imports gymnasium but not :mod:`swarm.gym_env`. Returns False where
    gymnasium is not installed.
    """
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return False
    for env_id, kwargs in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="swarm.gym_env:SwarmGymEnv", kwargs=dict(kwargs))
    return True


def make(name: str, num_envs: int = 1, num_agents: int = 10, **options: Any) -> SwarmEnv:
    """Build the batched env ``name`` (a key of :data:`ENVS`).

    It has B = ``num_envs`` worlds of N = ``num_agents`` agents.

    ``options`` are the fields of the task's config class (:class:`swarm.RendezvousConfig`,
    :class:`swarm.DispersionConfig`, :class:`swarm.PursuitConfig`, :class:`swarm.BoxClusteringConfig`), e.g.
    ``world_size``, ``torus``, ``max_steps``, ``culling``, ``radius``, ``k``. Observations of the returned
    env are graphs of B graphs; actions are ``[B, N, 2]``.
    """
    if not isinstance(name, str) or name not in ENVS:
        raise ConfigError(f"unknown env {name!r}; valid names: {', '.join(sorted(ENVS))}")
    env_class = ENVS[name]
    config = build_config(env_class.config_class, name, {"num_envs": num_envs, "num_agents": num_agents, **options})
    return env_class(config)


def config_options(name: str) -> dict[str, Any]:
    """Option name -> default value for env ``name`` (for docs and help texts)."""
    if name not in ENVS:
        raise ConfigError(f"unknown env {name!r}; valid names: {', '.join(sorted(ENVS))}")
    return {a.name: a.default for a in attrs.fields(ENVS[name].config_class)}


__all__.append("config_options")
