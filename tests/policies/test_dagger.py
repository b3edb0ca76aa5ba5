"""DAgger by simulator cloning: labels at the policy's own states, an unchanged episode, rounds that resume."""

import json
import subprocess
import sys

import pytest
import torch

from fabrivla_rl.cli import main
from fabrivla_rl.collectors.dagger import LabelJob, label_episodes, load_labels, run_episode
from fabrivla_rl.policies.fabrivla.data import chunk_targets


@pytest.fixture(scope="module")
def tiny_policy(demo_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("dagger_policy") / "run"
    assert (
        main(
            [
                "train",
                "--config",
                "tiny",
                "--data",
                str(demo_root),
                "--out",
                str(out),
                "--batch-size",
                "4",
                "--steps",
                "2",
                "--no-progress",
            ]
        )
        == 0
    )
    return str(out / "checkpoint")


def _job(policy, **kw):
    return LabelJob(
        policy, "mt50", ("reach-v3",), "train", episodes=1, image_size=28, max_episode_steps=12, workers=0, **kw
    )


def test_labelling_leaves_the_policy_episode_unchanged_and_labels_every_decision(tiny_policy):
    labelled, labels = run_episode(_job(tiny_policy), "reach-v3", 0)
    plain, none = run_episode(_job(tiny_policy, label=False), "reach-v3", 0)
    assert none is None
    assert {k: labelled[k] for k in ("steps", "decisions", "success")} == {
        k: plain[k] for k in ("steps", "decisions", "success")
    }
    n = labelled["decisions"]
    assert labels["actions"].shape == (n, 8, 4) and labels["pad"].shape == (n, 8)
    assert labels["frames"].shape == (n, 1, 3, 28, 28) and labels["frames"].dtype == torch.uint8
    assert torch.isfinite(labels["actions"]).all()


def test_the_first_label_is_the_experts_demonstrated_chunk_from_the_same_reset(tiny_policy, demo_root):
    from fabrivla_rl.data import DemoDataset

    _, labels = run_episode(_job(tiny_policy), "reach-v3", 0)
    steps, _ = DemoDataset(demo_root).load_episode("reach-v3", 0)
    chunk, pad = chunk_targets(steps["action"], 0, 8)
    assert not pad.any()
    torch.testing.assert_close(labels["actions"][0], chunk, atol=1e-5, rtol=0)


def test_labels_commit_per_episode_resume_and_load_as_training_samples(tiny_policy, tmp_path):
    job = LabelJob(
        tiny_policy, "mt50", ("reach-v3",), "train", episodes=2, image_size=28, max_episode_steps=9, workers=0
    )
    records = label_episodes(job, tmp_path / "labels", progress=False)
    assert [r["seed"] for r in records] == [0, 1]
    stamp = (tmp_path / "labels" / "reach-v3" / "000000" / "episode.json").stat().st_mtime_ns
    assert label_episodes(job, tmp_path / "labels", progress=False) == records  # resumed: nothing rerun
    assert (tmp_path / "labels" / "reach-v3" / "000000" / "episode.json").stat().st_mtime_ns == stamp
    samples = load_labels(tmp_path / "labels", "mt50")
    assert len(samples) == sum(r["decisions"] for r in records)
    assert set(samples.task_names()) == {"reach-v3"}
    from fabrivla_rl.errors import DataError

    with pytest.raises(DataError, match="another job"):
        label_episodes(
            LabelJob(
                tiny_policy, "mt50", ("reach-v3",), "train", episodes=3, image_size=28, max_episode_steps=9, workers=0
            ),
            tmp_path / "labels",
            progress=False,
        )


def test_a_round_fine_tunes_on_demonstrations_plus_labels_and_reports(tiny_policy, demo_root, tmp_path):
    out = tmp_path / "dagger"
    args = [
        "dagger",
        "--policy",
        tiny_policy,
        "--data",
        str(demo_root),
        "--out",
        str(out),
        "--rounds",
        "1",
        "--episodes",
        "1",
        "--steps",
        "2",
        "--batch-size",
        "4",
        "--tasks",
        "reach-v3",
        "--workers",
        "0",
        "--heldout",
        str(demo_root),
        "--eval-episodes",
        "1",
        "--max-steps",
        "9",
        "--no-progress",
    ]
    assert main(args) == 0
    report = json.loads((out / "dagger.json").read_text())
    row = report["rounds"][0]
    from fabrivla_rl.data import DemoDataset
    from fabrivla_rl.policies.fabrivla import preset
    from fabrivla_rl.policies.fabrivla.data import build_samples

    cfg = preset("tiny")
    demos = build_samples(DemoDataset(demo_root), cfg.head.horizon, cfg.cameras, cfg.state_dim, tasks=["reach-v3"])
    assert row["labelled_states"] >= 1 and row["samples"] == len(demos) + row["labelled_states"]
    assert 0 <= row["rollout_success"] <= 1 and row["dev_episodes"] == 1
    assert "50" in row["steps_curve"]
    assert "| 1 |" in (out / "dagger.md").read_text()
    # fine-tuned from the round-0 policy: its normalisation statistics are kept, its weights move
    from fabrivla_rl.policies.fabrivla import load_policy

    before, after = load_policy(tiny_policy), load_policy(row["policy"])
    assert torch.equal(before.action_norm.low, after.action_norm.low)
    assert torch.equal(before.action_norm.high, after.action_norm.high)
    assert any(not torch.equal(a, b) for a, b in zip(before.parameters(), after.parameters()))
    stamp = (out / "round_1" / "policy" / "train.json").stat().st_mtime_ns
    assert main(args) == 0  # resumed: the finished round is not trained again
    assert (out / "round_1" / "policy" / "train.json").stat().st_mtime_ns == stamp
    more = [a if a != "1" or args[i - 1] != "--rounds" else "2" for i, a in enumerate(args)]
    assert main(more) == 0  # more rounds: round 1 kept, round 2 added from the round-1 policy
    assert (out / "round_1" / "policy" / "train.json").stat().st_mtime_ns == stamp
    rows = json.loads((out / "dagger.json").read_text())["rounds"]
    assert [r["round"] for r in rows] == [1, 2] and rows[1]["labelled_policy"] == row["policy"]
    changed = [a if a != "2" or args[i - 1] != "--steps" else "3" for i, a in enumerate(more)]
    assert main(changed) == 2  # any other setting changed: refused


def test_dagger_cli_errors_are_one_line(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "fabrivla_rl.cli",
            "dagger",
            "--policy",
            str(tmp_path / "none"),
            "--data",
            str(tmp_path),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "not a checkpoint directory" in result.stderr


def test_train_joins_label_directories_and_refuses_a_bound_on_the_velocity_output(tiny_policy, demo_root, tmp_path):
    job = LabelJob(
        tiny_policy, "mt50", ("reach-v3",), "train", episodes=1, image_size=28, max_episode_steps=9, workers=0
    )
    records = label_episodes(job, tmp_path / "labels", progress=False)
    out = tmp_path / "ft"
    common = [
        "train",
        "--config",
        "tiny",
        "--data",
        str(demo_root),
        "--tasks",
        "reach-v3",
        "--batch-size",
        "4",
        "--steps",
        "1",
        "--init-from",
        tiny_policy,
        "--no-progress",
    ]
    assert main([*common, "--out", str(out), "--labels", str(tmp_path / "labels")]) == 0
    from fabrivla_rl.data import DemoDataset
    from fabrivla_rl.policies.fabrivla import preset
    from fabrivla_rl.policies.fabrivla.data import build_samples

    cfg = preset("tiny")
    demos = build_samples(DemoDataset(demo_root), cfg.head.horizon, cfg.cameras, cfg.state_dim, tasks=["reach-v3"])
    assert json.loads((out / "train.json").read_text())["samples"] == len(demos) + records[0]["decisions"]
    result = subprocess.run(
        [sys.executable, "-m", "fabrivla_rl.cli", *common, "--out", str(tmp_path / "b"), "--clean-bound", "1.05"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "clean_bound" in result.stderr and not (tmp_path / "b" / "train.json").exists()


def test_a_fine_tune_can_switch_a_velocity_head_to_the_bounded_clean_output(tiny_policy, demo_root, tmp_path):
    from fabrivla_rl.policies.fabrivla import load_policy

    assert load_policy(tiny_policy).config.head.prediction == "velocity"  # the premise
    out = tmp_path / "clean"
    args = ["train", "--config", "tiny", "--data", str(demo_root), "--tasks", "reach-v3", "--batch-size", "4"]
    args += ["--steps", "1", "--init-from", tiny_policy, "--prediction", "clean", "--clean-bound", "1.05"]
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    model = load_policy(out / "checkpoint")
    assert (model.config.head.prediction, model.config.head.clean_bound) == ("clean", 1.05)
    assert model.head.cfg.prediction == "clean"  # the sampler reads the head's own copy
    velocity, clean = load_policy(tiny_policy), model
    # the backbone carries over from the velocity checkpoint (one step at a small lr moves it little)
    name = next(n for n, _ in velocity.named_parameters() if not n.startswith("head."))
    before, after = dict(velocity.named_parameters())[name], dict(clean.named_parameters())[name]
    assert torch.allclose(before, after, atol=1e-2) and not torch.equal(before, after)
