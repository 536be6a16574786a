"""Errors raised by :mod:`swarm`.

Both are :class:`graphblocks.InputError` subclasses (so ``ValueError`` subclasses: ``except
ValueError`` catches them); messages name the field or option at fault, what was expected and what
was found.
"""

from __future__ import annotations

from graphblocks import InputError

__all__ = ["ActionError", "ConfigError"]


class ConfigError(InputError):
    """An unknown environment name, an unknown option, or an option with an invalid value.

    The message lists the valid names/options or states the allowed range.
    """


class ActionError(InputError):
    """Actions passed to ``env.step`` have the wrong type, shape, dtype or device, require grad, or
    contain NaN/inf. Raised before anything changed: the env is as it was before the call."""
