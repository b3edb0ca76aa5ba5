import importlib.util
import json
import subprocess
import sys

import pytest
import torch

from fabrivla_rl.cli import main
from fabrivla_rl.policies.fabrivla import load_policy
from fabrivla_rl.policies.fabrivla.data import chunk_targets


def test_chunks_past_the_end_repeat_the_last_action_and_are_flagged():
    actions = torch.arange(10.0).view(5, 2)
    chunk, pad = chunk_targets(actions, 3, 4)
    assert torch.equal(chunk, torch.tensor([[6.0, 7.0], [8.0, 9.0], [8.0, 9.0], [8.0, 9.0]]))
    assert pad.tolist() == [False, False, True, True]


def test_train_checkpoint_resume_and_loss_curve(demo_root, tmp_path):
    out = tmp_path / "run"
    args = [
        "train",
        "--config",
        "tiny",
        "--data",
        str(demo_root),
        "--out",
        str(out),
        "--batch-size",
        "4",
        "--checkpoint-every",
        "3",
        "--no-progress",
    ]
    assert main(args + ["--steps", "6"]) == 0
    ckpt = out / "checkpoint"
    files = {p.name for p in ckpt.iterdir()}
    assert {"model.safetensors", "config.json", "normalization.json", "optimizer.safetensors", "tokenizer"} <= files
    assert not any(name.endswith((".pt", ".pkl", ".bin")) for name in files)
    assert (out / "loss.png").stat().st_size > 1000
    state = json.loads((ckpt / "train_state.json").read_text())
    assert state["step"] == 6 and len(state["losses"]) == 6
    before = load_policy(ckpt).state_dict()
    assert main(args + ["--steps", "8", "--resume"]) == 0
    state = json.loads((ckpt / "train_state.json").read_text())
    assert state["step"] == 8 and len(state["losses"]) == 8 and state["losses"][:6] == state["losses"][:6]
    after = load_policy(ckpt).state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    norms = json.loads((ckpt / "normalization.json").read_text())
    assert norms["action"]["valid_dim"] == 4 and len(norms["action"]["low"]) == 24
    # TorchRL's CSV logger: one row per optimiser step, the resume going on in the same files
    from fabrivla_rl.policies.fabrivla.train import learning_rate, recipe
    from fabrivla_rl.policies.fabrivla.train_logs import read_csv_scalars

    losses = read_csv_scalars(out, "loss")
    assert sorted(losses) == list(range(1, 9))
    assert [losses[k] for k in range(1, 9)] == pytest.approx(state["losses"])
    cfg = recipe("tiny", steps=8, batch_size=4, checkpoint_every=3)
    assert read_csv_scalars(out, "lr") == pytest.approx({k + 1: learning_rate(cfg, k) for k in range(8)})
    assert all(v > 0 for v in read_csv_scalars(out, "samples_per_s").values())


def test_an_unknown_or_missing_logger_is_refused_before_anything_is_written(demo_root, tmp_path, capsys):
    base = ["train", "--config", "tiny", "--data", str(demo_root), "--steps", "1", "--no-progress"]
    assert main([*base, "--out", str(tmp_path / "a"), "--logger", "neptune"]) == 2
    assert "unknown --logger neptune" in capsys.readouterr().err and not (tmp_path / "a").exists()
    missing = next((k for k in ("tensorboard", "wandb") if importlib.util.find_spec(k) is None), None)
    if missing:
        assert main([*base, "--out", str(tmp_path / "b"), "--logger", missing]) == 2
        assert f"needs the {missing} package" in capsys.readouterr().err and not (tmp_path / "b").exists()


def test_train_cli_errors_are_one_line(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "fabrivla_rl.cli",
            "train",
            "--config",
            "tiny",
            "--data",
            str(tmp_path / "none"),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "not a demonstration dataset" in result.stderr


def test_near_constant_dims_are_normalised_as_constants_not_stretched_into_noise():
    from fabrivla_rl.policies.fabrivla.processor import MIN_RANGE, Normalizer

    g = torch.Generator().manual_seed(0)
    values = torch.stack(
        [
            torch.rand(500, generator=g) * 1.2 - 0.5,  # a real range
            (torch.rand(500, generator=g) - 0.5) * 2e-4,  # round-off around 0 (an unused joint)
            torch.full((500,), 0.3),
        ],
        dim=-1,
    )  # exactly constant
    norm = Normalizer(padded_dim=6, valid_dim=3).fit(values)
    x = norm.normalize(values)
    assert x[:, 0].min() == pytest.approx(-1, abs=1e-5) and x[:, 0].max() == pytest.approx(1, abs=1e-5)
    assert x[:, 1].abs().max() < 0.25 and x[:, 2].abs().max() < 1e-6  # near 0, not spread over [-1, 1]
    # an error of 1 in normalised units moves such a dim by MIN_RANGE / 2 in env units, not by 1
    assert (norm.denormalize(x + 1)[:, 1:3] - values[:, 1:3]).abs().max() <= MIN_RANGE / 2 + 1e-6
    assert torch.equal(x[:, 3:], torch.zeros(500, 3))
    assert torch.allclose(norm.denormalize(x)[:, :3], values, atol=1e-6)
    assert (values[:, 1].max() - values[:, 1].min()) < MIN_RANGE
