"""``python -m ppo.sweeps``: the sweep commands of ``python -m ppo`` (see :mod:`ppo.sweeps.cli`)."""

import sys

from .cli import main

sys.exit(main())
