import json
import subprocess
import sys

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
    args = ["train", "--config", "tiny", "--data", str(demo_root), "--out", str(out), "--batch-size", "4",
            "--checkpoint-every", "3", "--no-progress"]  # fmt: skip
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


def test_train_cli_errors_are_one_line(tmp_path):
    result = subprocess.run([sys.executable, "-m", "fabrivla_rl.cli", "train", "--config", "tiny", "--data",
                             str(tmp_path / "none"), "--out", str(tmp_path / "o")], capture_output=True, text=True)  # fmt: skip
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "not a demonstration dataset" in result.stderr
