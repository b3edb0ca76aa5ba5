"""Replaying ranked episodes by seed: the same episode again, now with a control-rate video."""

import imageio.v3 as iio

from fabrivla_rl.collectors import CollectConfig, RunBuffer, build_plan
from fabrivla_rl.pipelines.collection import run_plan
from fabrivla_rl.pipelines.replay import replay_with_video
from fabrivla_rl.policies.loading import load_collection_policy
from tests.toy_suite import REFERENCE, TASKS

QUIET = dict(progress=False, say=lambda *a, **k: None)


def test_a_replay_by_seed_reproduces_the_episode_and_writes_its_video(toy_checkpoints, tmp_path):
    loaded = load_collection_policy(toy_checkpoints[0])
    config = CollectConfig(image_size=28, workers=2, thumbnail_size=8)
    run_plan(build_plan(REFERENCE, list(TASKS), 1), tmp_path / "run", loaded, config, **QUIET)
    rows = {r.item: r for r in RunBuffer(tmp_path / "run").episode_rows()}
    replays = replay_with_video(tmp_path / "run", [0, 1], loaded, config, scratch=tmp_path / "replays", say=print)
    for replay in replays:
        assert replay.matches, (replay.stored, replay.replayed)
        assert replay.video == tmp_path / "run" / "videos" / f"{replay.item:06d}.mp4"
        assert iio.imread(replay.video).shape[0] == rows[replay.item].length + 1  # every control step
    # another policy does not reproduce the stored episode: the check can fail
    other = load_collection_policy(toy_checkpoints[1])
    said = []
    (replay,) = replay_with_video(tmp_path / "run", [1], other, config, scratch=tmp_path / "other", say=said.append)
    assert not replay.matches and "differs from the stored one" in said[0]
    assert replay.video.is_relative_to(tmp_path / "other")  # kept aside: the run's video stays the faithful one
    assert iio.imread(tmp_path / "run" / "videos" / "000001.mp4").shape[0] == rows[1].length + 1
