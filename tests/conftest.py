"""Shared fixtures: small frames keep rendering cheap on CPU machines."""

import pytest
import torch

import fabrivla_rl  # noqa: F401  (selects the GL backend before torchrl imports mujoco)

SMALL = (64, 64)


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)
