"""Shared fixtures: small frames keep rendering cheap on CPU machines."""

import os

import pytest

import fabrivla_rl  # noqa: F401  (selects the GL backend before torchrl imports mujoco)
from fabrivla_rl.threads import OVERRIDE, set_torch_threads

# every process of a test, commands and training included, at one torch thread: what the golden
# reports were made at (a thread count can change a float sum's rounding)
os.environ.setdefault(OVERRIDE, "1")

SMALL = (64, 64)


@pytest.fixture(autouse=True)
def _one_thread():
    set_torch_threads(1)


@pytest.fixture(autouse=True, scope="module")
def _no_worker_pools_across_modules():
    """Expert-state worker pools live between builds; a test module leaves none to the next."""
    yield
    from fabrivla_rl.collectors.expert_states import close_worker_pools

    close_worker_pools()
