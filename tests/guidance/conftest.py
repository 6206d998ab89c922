"""Guidance tests run torch on one intra-op thread (restored afterwards): a second thread stalls at
OpenMP barriers on a busy 2-core machine and makes the small convolutions here several times slower."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
