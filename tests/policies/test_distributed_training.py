"""Data-parallel training: the result does not depend on how the global batch is split.

Two ``torchrun`` processes (gloo, CPU) against one process, and gradient accumulation
against none (batches prepared in a DataLoader worker), on the same real demonstrations; then a checkpoint the two processes wrote
resumes in one process and lands where an uninterrupted single-process run does.
"""

import json
import os
import shutil
import subprocess
import sys

import pytest
import torch
from safetensors.torch import load_file

from fabrivla_rl.cli import main

pytestmark = pytest.mark.slow
TOL = 1e-5  # float round-off of summing gradients in another order


def _args(data, out, steps, *extra):
    return [
        "train",
        "--config",
        "tiny",
        "--data",
        str(data),
        "--out",
        str(out),
        "--batch-size",
        "4",
        "--steps",
        str(steps),
        "--checkpoint-every",
        "3",
        "--device",
        "cpu",
        "--no-progress",
        *extra,
    ]


def _weights(out):
    return load_file(str(out / "checkpoint" / "model.safetensors"))


def _max_diff(a, b):
    return max((a[k] - b[k]).abs().max().item() for k in a)


def test_two_processes_accumulation_and_resume_match_one_process(demo_root, tmp_path):
    env = os.environ | {"OMP_NUM_THREADS": "1", "MASTER_PORT": "29533"}
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "-m", "fabrivla_rl.cli"]
    two = tmp_path / "two"
    result = subprocess.run(torchrun + _args(demo_root, two, 3), env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((two / "checkpoint" / "train_state.json").read_text())["launch"]["processes"] == 2

    one = tmp_path / "one"
    assert main(_args(demo_root, one, 3)) == 0
    accumulated = tmp_path / "accumulated"
    assert main(_args(demo_root, accumulated, 3, "--accumulate", "2", "--data-workers", "1")) == 0
    w1, w2, wa = _weights(one), _weights(two), _weights(accumulated)
    assert _max_diff(w1, w2) < TOL and _max_diff(w1, wa) < TOL
    moved = [k for k in w1 if "gate" in k or "head.out" in k]
    assert moved and all(w1[k].abs().sum() > 0 for k in moved)  # a real step was taken

    # the two-process checkpoint resumes in one process and reaches the uninterrupted run
    straight = tmp_path / "straight"
    assert main(_args(demo_root, straight, 5)) == 0
    resumed = tmp_path / "resumed"
    shutil.copytree(two, resumed)
    assert main(_args(demo_root, resumed, 5, "--resume")) == 0
    assert _max_diff(_weights(straight), _weights(resumed)) < TOL
    state = json.loads((resumed / "checkpoint" / "train_state.json").read_text())
    assert state["step"] == 5 and state["train_config"]["noise_scheme"] == "keyed"
    assert state["launch"]["processes"] == 1


def test_a_batch_that_does_not_split_is_refused_in_one_line(demo_root, tmp_path, capsys):
    assert main(_args(demo_root, tmp_path / "x", 2, "--accumulate", "3")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "global batch 4 must divide" in err[0]


def test_training_noise_is_keyed_by_seed_step_and_sample_not_by_the_split():
    from fabrivla_rl.policies.fabrivla.batches import batch_indices, sample_noise

    eps, t = sample_noise(0, 7, range(8), (4, 3))
    eps_b, t_b = sample_noise(0, 7, range(4, 8), (4, 3))  # the second process's half
    assert torch.equal(eps[4:], eps_b) and torch.equal(t[4:], t_b)
    assert not torch.equal(sample_noise(0, 8, range(8), (4, 3))[0], eps)  # another step, other noise
    assert eps.min() >= -1 and eps.max() <= 1 and 0 < t.min() and t.max() < 1
    assert torch.equal(batch_indices(3, 5, 100, 16), batch_indices(3, 5, 100, 16))
    assert not torch.equal(batch_indices(3, 5, 100, 16), batch_indices(3, 6, 100, 16))
    # t ~ Beta(2, 2): mean 1/2, variance 1/20; 4,000 draws put the sample mean within 0.5 ± 0.02 (5.6 sigma)
    _, many = sample_noise(1, 0, range(4000), (1, 1))
    assert abs(many.mean().item() - 0.5) < 0.02 and abs(many.var().item() - 0.05) < 0.01
