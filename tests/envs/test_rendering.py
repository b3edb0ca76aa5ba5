"""Render presets: each configures what it claims, is deterministic, and stays close to legacy where it says so."""

import pytest
import torch
from tensordict import TensorDict

from fabrivla_rl.envs.rendering import DEFAULT_PRESET, RENDER_PRESETS, render_preset
from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv
from fabrivla_rl.errors import ConfigurationError

SIZE = (48, 48)


def frames(preset: str, steps: int = 4, task: str = "pick-place-v3") -> list[torch.Tensor]:
    env = MetaWorldEnv(task, image_size=SIZE, render_preset=preset)
    out = [env.reset(TensorDict({"episode_seed": 140_003}))["observation", "image", "corner2"]]
    for k in range(steps):
        td = env.step(TensorDict({"action": torch.tensor([0.6, -0.4, 0.3, (-1.0) ** k])}))["next"]
        out.append(td["observation", "image", "corner2"])
    env.close()
    return out


@pytest.mark.parametrize("name, shadow, samples", [("legacy", 4096, 4), ("faithful", 1024, 4), ("fast", 512, 0)])
def test_each_preset_configures_the_scene_it_claims(name, shadow, samples):
    env = MetaWorldEnv("reach-v3", image_size=SIZE, render_preset=name)
    vis = env._sim.model.vis
    assert (vis.quality.shadowsize, vis.quality.offsamples) == (shadow, samples)
    buffer = (vis.global_.offwidth, vis.global_.offheight)
    assert buffer == SIZE if RENDER_PRESETS[name].buffer == "image" else buffer >= (640, 480)
    env.close()


def test_frames_are_deterministic_per_preset_and_change_between_steps():
    fast, again = frames("fast"), frames("fast")
    assert all(torch.equal(a, b) for a, b in zip(fast, again))  # same preset and seed: same bytes
    assert len({f.sum().item() for f in fast}) == len(fast)  # every step shows a new scene


def test_presets_stay_within_their_stated_distance_of_legacy():
    legacy = frames("legacy")
    for name, bound in (("faithful", 0.25), ("fast", 5.0)):
        diffs = [(a.float() - b.float()).abs().mean().item() for a, b in zip(frames(name), legacy)]
        assert max(diffs) <= bound, (name, diffs)
        assert max(diffs) > 0  # the preset did change the rendering
    assert DEFAULT_PRESET in RENDER_PRESETS


def test_frames_keep_changing_when_another_renderer_of_another_preset_closes():
    """The stale-renderer regression, across presets."""
    a = MetaWorldEnv("reach-v3", image_size=SIZE, render_preset="fast")
    b = MetaWorldEnv("reach-v3", image_size=SIZE, render_preset="legacy")
    a.reset(TensorDict({"episode_seed": 140_000}))
    b.close()
    shots = [
        a.step(TensorDict({"action": torch.tensor([1.0, 0.0, 0.0, 0.0])}))["next", "observation", "image", "corner2"]
        for _ in range(3)
    ]
    assert not torch.equal(shots[0], shots[-1]) and shots[-1].float().std() > 10
    a.close()


def test_unknown_presets_are_refused_even_without_cameras():
    with pytest.raises(ConfigurationError, match="unknown render preset 'pretty'"):
        MetaWorldEnv("reach-v3", cameras=(), render_preset="pretty")
    assert render_preset("fast").samples == 0
