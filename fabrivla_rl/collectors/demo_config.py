"""What an expert demonstration collection collects (light: the CLI builds its options from it).

The collection itself is :func:`fabrivla_rl.collectors.demos.collect_demos`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fabrivla_rl.envs.rendering import DEFAULT_PRESET, render_preset
from fabrivla_rl.envs.suite import DEFAULT_SUITE, get_suite
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.options import setting


@dataclass(frozen=True)
class DemoConfig:
    """What to collect. ``settings()`` must match when a dataset is resumed.

    ``cameras`` and ``max_episode_steps`` default to the suite's. ``scene_mix`` randomises a
    scene setting over episodes, e.g. ``{"lighting": ("day", "night")}``: episode seed ``s``
    runs in value ``values[s % len(values)]`` (:func:`scene_for`), so the mix is balanced over
    consecutive seeds and a pure function of the seed on resume.

    Examples:
        >>> collect_demos(DemoConfig(("reach-v3",), episodes=2, image_size=64), "runs/demos")
    """

    tasks: tuple[str, ...] = field(metadata=setting("comma list of task names and/or tiers (easy, hard, all)"))
    split: str = field(default="train", metadata=setting("seed split: train, dev, scale-fit, calibration, test, eval"))
    episodes: int = field(default=10, metadata=setting("episodes per task"))
    first_episode: int = field(default=0, metadata=setting("index of the first episode in the split"))
    cameras: tuple[str, ...] | None = field(
        default=None, metadata=setting("comma list of cameras ('' for none; default: the suite's)")
    )
    image_size: int = field(default=224, metadata=setting("stored frame size"))
    image_stride: int = field(default=5, metadata=setting("store a frame every N control steps"))
    max_episode_steps: int | None = field(
        default=None, metadata=setting("episode horizon in control steps (default: the suite's)", flag="--max-steps")
    )
    keep_failed: bool = field(default=False, metadata=setting("also keep episodes where the expert failed"))
    workers: int = field(default=2, metadata=setting("parallel worker processes (0/1: in-process)"))
    suite: str = DEFAULT_SUITE
    render_preset: str = DEFAULT_PRESET
    extra: dict = field(default_factory=dict)
    scene_mix: dict = field(default_factory=dict, metadata=setting(flag="--scene"))

    def __post_init__(self):
        suite = get_suite(self.suite)
        for name, values in self.scene_mix.items():
            known = suite.scene_settings.get(name)
            if known is None:
                raise ConfigurationError(
                    f"scene_mix {name}=...: the {self.suite} suite has no scene setting "
                    f"'{name}' (it has: {', '.join(suite.scene_settings) or 'none'})",
                    settings=("scene_mix",),
                )
            bad = [v for v in values if v not in known]
            if not values or bad:
                raise ConfigurationError(
                    f"scene_mix {name}=...: unknown value(s) {bad or '(none given)'}; choose from {', '.join(known)}",
                    settings=("scene_mix",),
                )
        object.__setattr__(self, "scene_mix", {k: tuple(v) for k, v in self.scene_mix.items()})
        object.__setattr__(self, "tasks", tuple(suite.resolve_tasks(list(self.tasks))))
        if self.cameras is None:
            object.__setattr__(self, "cameras", suite.cameras)
        if self.max_episode_steps is None:
            object.__setattr__(self, "max_episode_steps", suite.embodiment.horizon)
        suite.layouts.split(self.split)
        render_preset(self.render_preset)
        if self.episodes < 1:
            raise ConfigurationError(f"episodes must be >= 1, got {self.episodes}", settings=("episodes",))
        if self.image_stride < 1:
            raise ConfigurationError(f"image_stride must be >= 1, got {self.image_stride}", settings=("image_stride",))
        if self.image_size < 8:  # the renderers' floor, before the dataset directory exists
            raise ConfigurationError(f"image_size must be at least 8, got {self.image_size}", settings=("image_size",))
        if self.workers < 0:
            raise ConfigurationError(f"workers must be >= 0, got {self.workers}", settings=("workers",))

    def seeds(self) -> list[int]:
        split = get_suite(self.suite).layouts.split(self.split)
        return [split.seed(i) for i in range(self.first_episode, self.first_episode + self.episodes)]

    def settings(self) -> dict:
        return {
            "suite": self.suite,
            "split": get_suite(self.suite).layouts.split(self.split).split,
            "cameras": list(self.cameras),
            "image_size": self.image_size,
            "image_stride": self.image_stride,
            "max_episode_steps": self.max_episode_steps,
            "keep_failed": self.keep_failed,
            "render_preset": self.render_preset,
        } | ({"scene_mix": {k: list(v) for k, v in self.scene_mix.items()}} if self.scene_mix else {})


def scene_for(settings: dict, seed: int) -> dict[str, str]:
    """The scene settings episode ``seed`` is collected in (empty without a ``scene_mix``)."""
    return {k: values[seed % len(values)] for k, values in settings.get("scene_mix", {}).items()}
