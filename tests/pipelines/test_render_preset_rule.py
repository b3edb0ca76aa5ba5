"""One rule for the frames a run renders: asked for, else the policy's own, else the default —
for closed-loop collection and for the expert-state decisions a JCAC set is calibrated on alike."""

from fabrivla_rl.collectors import CollectConfig
from fabrivla_rl.envs.rendering import DEFAULT_PRESET, LEGACY_PRESET, preset_for
from fabrivla_rl.policies.loading import load_collection_policy
from fabrivla_rl.studies.jcac.run import _builds


def test_the_rule():
    assert preset_for(None) == DEFAULT_PRESET
    assert preset_for(LEGACY_PRESET) == LEGACY_PRESET  # a checkpoint sees the frames it was trained on
    assert preset_for(LEGACY_PRESET, asked="faithful") == "faithful"


def test_a_policy_without_a_preset_is_calibrated_on_the_frames_it_is_collected_on():
    expert = load_collection_policy("expert", suite="mt50")
    assert expert.render_preset is None
    builds = _builds(expert, ["reach-v3"], {"calibration": 10, "test": 10}, image_size=32)
    collected = CollectConfig(render_preset=preset_for(expert.render_preset)).for_suite("mt50").render_preset
    assert {b.render_preset for b in builds.values()} == {collected} == {DEFAULT_PRESET}
