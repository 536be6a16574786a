"""Errors raised by :mod:`ppo`.

Bad input (exit status 1 from ``python -m ppo``) is a :class:`graphblocks.InputError`, the base of
the bad-input errors of graphblocks, swarm and ppo: :class:`ConfigError` (a configuration value;
``ppo.sweeps.SpecError`` for sweep specs), :class:`CheckpointError` (a checkpoint file that cannot
be read), :class:`RunLockedError` (another process trains the run) and :class:`StatisticsError`
(scores :mod:`ppo.statistics` cannot aggregate). :class:`NonFiniteError`
(exit status 3) is not about the input: training produced a NaN or infinity.
"""

from __future__ import annotations

from graphblocks import InputError

__all__ = ["CheckpointError", "ConfigError", "NonFiniteError", "RunLockedError", "StatisticsError"]


class ConfigError(InputError):
    """A configuration value is unknown, of the wrong type or out of range (the key is named)."""


class CheckpointError(InputError):
    """A checkpoint file is missing, truncated or not a ppo checkpoint (the file is named, and what to do)."""


class RunLockedError(InputError):
    """Another live process trains the run directory (its pid and host are named)."""


class StatisticsError(InputError):
    """Bad input to :mod:`ppo.statistics`: empty, non-finite or mis-shaped scores, a confidence outside (0, 1)."""


class NonFiniteError(RuntimeError):
    """A NaN or infinity in an observation, the loss or the gradients stopped training."""
