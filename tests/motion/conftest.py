"""Shared fixtures of the motion tests: the models (loaded once per session) and devices."""

import os

import pytest
import torch

os.environ.setdefault("ANNY_CACHE_DIR", "/tmp/anny_cache")

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(scope="session")
def body():
    from havefun.body import load_model

    return load_model("body")


@pytest.fixture(scope="session")
def hand():
    from havefun.body import load_model

    return load_model("hand")


@pytest.fixture(params=DEVICES)
def device(request):
    return torch.device(request.param)
