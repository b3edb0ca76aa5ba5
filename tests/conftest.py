"""Shared fixtures: small frames keep rendering cheap on CPU machines."""

import pytest
import torch

import fabrivla_rl  # noqa: F401  (selects the GL backend before torchrl imports mujoco)

SMALL = (64, 64)


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(autouse=True, scope="module")
def _no_worker_pools_across_modules():
    """Expert-state worker pools live between builds; a test module leaves none to the next."""
    yield
    from fabrivla_rl.collectors.expert_states import close_worker_pools

    close_worker_pools()
