"""The base of every bad-input error of this distribution (graphblocks, swarm and ppo).

::

    ValueError
    └── InputError                  an argument, option, field or file is invalid; the message names it
        ├── graphblocks: GraphValidationError, AggregationError, ModelInputError
        ├── swarm: ConfigError, ActionError
        └── ppo: ConfigError (SpecError), CheckpointError, RunLockedError

``except graphblocks.InputError`` catches exactly the errors that blame the caller's input (the
command line of ``python -m ppo`` turns them into one-line messages and exit status 1); any other
exception is a bug or an environment failure and keeps its traceback. Each is a ``ValueError``, so
``except ValueError`` keeps working.
"""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """An argument, option, field or file given by the caller is invalid.

    The message names it, what was expected and what was found, in one line.
    """
