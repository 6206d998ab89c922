"""Test-session settings: torch on one intra-op thread.

The tested ops are small and Warp's CPU kernels are single-threaded; on a shared 2-core machine a
second torch thread stalls at OpenMP barriers and made the suite several times slower.
"""

import torch

torch.set_num_threads(1)
