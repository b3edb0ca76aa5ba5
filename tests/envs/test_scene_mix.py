"""A scene setting mixed over episodes by layout seed: demonstrations, expert states and run conditions."""

import subprocess
import sys

import pytest

from fabrivla_rl.collectors.demos import DemoConfig, collect_demos, scene_for
from fabrivla_rl.data import DemoDataset
from fabrivla_rl.envs.conditions import SceneSetting, check_condition
from fabrivla_rl.errors import ConfigurationError


def test_the_mix_is_balanced_over_consecutive_seeds_and_a_function_of_the_seed():
    settings = {"scene_mix": {"lighting": ["day", "night"]}}
    assert [scene_for(settings, s)["lighting"] for s in range(4)] == ["day", "night", "day", "night"]
    assert scene_for({}, 3) == {}
    mix = SceneSetting("lighting", "day|night")
    assert [mix.value_for(s) for s in (100_000, 100_001)] == ["day", "night"]
    assert SceneSetting("lighting", "night").value_for(None) == "night"
    with pytest.raises(ConfigurationError, match="episode seed"):
        mix.value_for(None)


def test_demonstrations_alternate_day_and_night_frames(tmp_path):
    config = DemoConfig(
        ("cube_to_tray",),
        split="dev",
        episodes=2,
        image_size=32,
        image_stride=10,
        workers=0,
        suite="d1t",
        scene_mix={"lighting": ("day", "night")},
    )
    collect_demos(config, tmp_path / "demos", progress=False)
    data = DemoDataset(tmp_path / "demos")
    assert data.manifest()["settings"]["scene_mix"] == {"lighting": ["day", "night"]}
    mean = {}
    for record in data.records():
        _, frames = data.load_episode(record.task, record.seed)
        mean[record.seed % 2] = float(frames["image", "third_person"].float().mean())
    assert mean[1] < 0.5 * mean[0]  # the odd seed ran at night


def test_expert_state_decisions_are_seen_in_the_conditions_scene():
    from fabrivla_rl.collectors.expert_states import ExpertStateBuild, expert_state

    def frame_mean(condition, seed):
        build = ExpertStateBuild(
            "d1t",
            ("cube_to_tray",),
            "calibration",
            2,
            n_exec=10,
            cameras=("third_person",),
            image_size=32,
            condition=condition,
        )
        td = expert_state(build, "cube_to_tray", seed)
        return float(td["observation", "image", "third_person"].float().mean())

    day, night = frame_mean("nominal", 120_000), frame_mean("lighting@night", 120_000)
    assert night < 0.5 * day  # before, the builder ignored scene settings and rendered by day
    assert frame_mean("lighting@day|night", 120_000) == pytest.approx(day)
    assert frame_mean("lighting@day|night", 120_001) < 0.5 * frame_mean("nominal", 120_001)


def test_mixed_conditions_are_checked_value_by_value():
    assert check_condition("lighting@day|night", "d1t") == "lighting@day|night"
    with pytest.raises(ConfigurationError):
        check_condition("lighting@day|dusk", "d1t")


@pytest.mark.parametrize(
    "scene, message",
    [("weather=rain", "no scene setting 'weather'"), ("lighting=dusk", "unknown value"), ("lighting", "SETTING=V1,V2")],
)
def test_bad_scene_mixes_are_refused_in_one_line(tmp_path, scene, message):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "fabrivla_rl.cli",
            "collect-demos",
            "--suite",
            "d1t",
            "--tasks",
            "cube_to_tray",
            "--episodes",
            "1",
            "--out",
            str(tmp_path / "d"),
            "--scene",
            scene,
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert message in result.stderr
    assert not (tmp_path / "d").exists()


def test_dagger_rollouts_run_in_the_demonstrations_scene_mix(tmp_path):
    from fabrivla_rl.cli import main
    from fabrivla_rl.collectors.dagger import LabelJob, run_episode

    config = DemoConfig(("cube_to_tray",), episodes=1, image_size=32, image_stride=10, workers=0, suite="d1t")
    collect_demos(config, tmp_path / "demos", progress=False)
    assert (
        main(
            [
                "train",
                "--config",
                "tiny",
                "--data",
                str(tmp_path / "demos"),
                "--out",
                str(tmp_path / "run"),
                "--batch-size",
                "2",
                "--steps",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    job = LabelJob(
        str(tmp_path / "run" / "checkpoint"),
        "d1t",
        ("cube_to_tray",),
        "train",
        2,
        image_size=32,
        max_episode_steps=2,
        workers=0,
        scene_mix=(("lighting", ("day", "night")),),
    )
    (day, day_labels), (night, night_labels) = (run_episode(job, "cube_to_tray", s) for s in job.seeds())
    assert (day["scene"], night["scene"]) == ({"lighting": "day"}, {"lighting": "night"})
    assert night_labels["frames"].float().mean() < 0.5 * day_labels["frames"].float().mean()
