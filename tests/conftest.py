"""Suite-wide settings.

Tests run with one torch thread: on a busy 2-core machine, torch's default OpenMP threads make tiny
ops (the bulk of these tests) many times slower, and one thread keeps CPU results reproducible.
"""

import torch

torch.set_num_threads(1)
