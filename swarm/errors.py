"""Errors raised by :mod:`swarm`.

Both are ``ValueError`` subclasses, so ``except ValueError`` catches them; messages name the field
or option at fault, what was expected and what was found.
"""

from __future__ import annotations

__all__ = ["ActionError", "ConfigError"]


class ConfigError(ValueError):
    """An unknown environment name, an unknown option, or an option with an invalid value.

    The message lists the valid names/options or states the allowed range.
    """


class ActionError(ValueError):
    """Actions passed to ``env.step`` have the wrong type, shape, dtype, or contain NaN/inf."""
