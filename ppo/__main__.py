"""``python -m ppo``: see :mod:`ppo.cli`."""

import sys

from .cli import main

sys.exit(main())
