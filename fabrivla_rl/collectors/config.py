"""How a closed-loop run is carried out (:class:`CollectConfig`), apart from the collector that runs it.

A light module (no torch, no simulator) so that the command line can build its collection
options from the dataclass's fields (:mod:`fabrivla_rl.options`) without loading the collector.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from fabrivla_rl.envs.suite import get_suite
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.options import setting

REFERENCE_AND_LATENCY = (
    "expert references (reference_fraction > 0) clone the simulator at the decision's "
    "rendered state, which a deferred tail (latency_steps > 0) has moved on from; use one "
    "or the other"
)
LAYOUTS = ("batched", "per-env", "vectorized")
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class CollectConfig:
    """How to run a plan. The first five fields are the run's identity (checked on resume).

    ``n_exec``, ``cameras`` and ``max_episode_steps`` default to the plan's suite
    (:meth:`for_suite`); ``render_preset`` to :data:`DEFAULT_PRESET` (the ``collect`` and
    ``eval`` commands first try the checkpoint's own preset).

    ``latency_steps=d > 0``: asynchronous execution with a latency budget of ``d`` control
    steps: decision k+1 is computed from the observation rendered ``d`` steps before prefix
    k ends, while those steps run, and its chunk is executed from index ``d``
    (:mod:`fabrivla_rl.envs.deferred`, :mod:`fabrivla_rl.policies.latency`). ``concurrent``
    (default) runs those steps in a thread; ``False`` runs them serially, with the same
    episode: it changes wall time only, so it is not part of the run's identity.

    Examples:
        >>> config = CollectConfig(workers=2, image_size=64).for_suite("mt50")
        >>> config.n_exec, config.max_episode_steps, config.render_preset
        (5, 400, 'fast')
    """

    n_exec: int | None = None
    cameras: tuple[str, ...] | None = None
    image_size: int = field(default=112, metadata=setting("camera frame size"))
    render_preset: str | None = None
    max_episode_steps: int | None = field(
        default=None,
        metadata=setting(
            "episode horizon in control steps (default: the suite's)", flag="--max-steps", metavar="STEPS"
        ),
    )
    policy: str = "expert+noise"  # a label of the policy (a checkpoint path, ...)
    workers: int = field(
        default=1,
        # in-process by default for library callers (no worker start-up); the commands use both cores
        metadata=setting("parallel env workers", command_default=2),
    )
    layout: str = field(
        default="batched",
        metadata=setting(
            "batched: one policy call per step over all workers; per-env: a policy copy per worker; "
            "vectorized: one batched simulator (ManiSkill's GPU simulation) with --workers sub-envs",
            choices=LAYOUTS,
        ),
    )
    backend: str = field(default="local", metadata=setting("where the env workers run", choices=BACKENDS))
    ray_address: str | None = field(
        default=None, metadata=setting("address of an existing Ray cluster (default: start one)")
    )
    thumbnail_size: int = 32
    first_k: int = 5  # radius summary over the first k decisions of an episode
    video: bool = field(
        default=False,
        metadata=setting(
            "write one MP4 per episode under OUT/videos, every control step rendered (slower: a render per step)"
        ),
    )
    video_fps: float | None = None  # default: the suite's control rate (else 10)
    reference_fraction: float = field(
        default=0.0,
        metadata=setting(
            "share of decisions that get the scripted expert's prefix by simulator cloning (default 0)",
            flag="--references",
            metavar="FRACTION",
        ),
    )
    drawn_window: int = field(
        default=0,
        metadata=setting(
            "on-policy calibration: an expert reference (simulator cloning) also at one seeded decision "
            "D ~ U{0..K-1} of each episode (default 0: none)",
            metavar="K",
        ),
    )
    stop_at_drawn: bool = field(
        default=False,
        metadata=setting(
            "end each episode right after its drawn decision (calibration episodes; needs --drawn-window)"
        ),
    )
    replan_threshold: float | None = field(
        default=None,
        metadata=setting(
            "radius-triggered replanning: run only --replan-steps actions of a prefix whose largest JCAC "
            "radius exceeds RADIUS (needs --jcac; 'inf' is fixed H_e; default: off)",
            metavar="RADIUS",
        ),
    )
    replan_monitor: str | None = field(
        default=None,
        metadata=setting(
            "context-triggered replanning: run only --replan-steps actions of a prefix whose context the kNN "
            "monitor in DIR flags (jcac-study writes one into <out>/context_shift; default: off)",
            metavar="DIR",
        ),
    )
    replan_steps: int = field(default=1, metadata=setting("actions run when the rule fires"))
    latency_steps: int = field(
        default=0,
        metadata=setting(
            "asynchronous execution: the next decision is computed from the observation D steps before a "
            "prefix ends, while those steps run, and its chunk is executed from index D (needs a "
            "checkpoint; 0..H_e-1; default 0: synchronous)",
            metavar="D",
        ),
    )
    concurrent: bool = True  # latency_steps > 0: run them in a thread while the policy is queried (--serial: not)

    def __post_init__(self):
        if self.workers < 1:
            raise ConfigurationError(f"workers must be >= 1, got {self.workers}")
        if self.layout not in LAYOUTS:
            raise ConfigurationError(f"unknown layout '{self.layout}'; choose {', '.join(LAYOUTS)}")
        if self.backend not in BACKENDS:
            raise ConfigurationError(f"unknown backend '{self.backend}'; choose {' or '.join(BACKENDS)}")
        if self.render_preset is not None:
            from fabrivla_rl.envs.rendering import render_preset  # loads MuJoCo: only when a preset is named

            render_preset(self.render_preset)
        if self.first_k < 1:
            raise ConfigurationError(f"first_k must be >= 1, got {self.first_k}")
        if not 0 <= self.reference_fraction <= 1:
            raise ConfigurationError(f"reference_fraction must be in [0, 1], got {self.reference_fraction}")
        if self.drawn_window < 0 or (self.stop_at_drawn and not self.drawn_window):
            raise ConfigurationError(
                f"the drawn decision window must be >= 1 to stop at it (got {self.drawn_window})",
                settings=("drawn_window",),
            )
        if self.image_size < 8:  # the renderers' floor, checked before any run directory exists
            raise ConfigurationError(
                f"image size must be at least 8x8, got {self.image_size}", settings=("image_size",)
            )
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ConfigurationError(f"max_episode_steps (--max-steps) must be >= 1, got {self.max_episode_steps}")
        if self.replan_threshold is not None and (
            self.replan_threshold != self.replan_threshold or self.replan_threshold < 0
        ):
            raise ConfigurationError(f"the replanning threshold must be >= 0 (or inf), got {self.replan_threshold}")
        if self.replan_threshold is not None and self.replan_monitor is not None:
            raise ConfigurationError(
                "replanning takes one trigger: a radius threshold or a context monitor, not both",
                settings=("replan_threshold", "replan_monitor"),
            )
        if self.n_exec is not None and self.replans and not 1 <= self.replan_steps < self.n_exec:
            raise ConfigurationError(
                f"replan_steps must be in 1..{self.n_exec - 1} (H_e = {self.n_exec}), got {self.replan_steps}"
            )
        if self.latency_steps:
            from fabrivla_rl.envs.executor import check_latency

            # the bound d < H_e is checked once H_e is known (for_suite builds the config again)
            check_latency(
                self.latency_steps,
                self.latency_steps + 1 if self.n_exec is None else self.n_exec,
                variable_length=self.replans,
            )
            if self.reference_fraction > 0 or self.drawn_window:
                raise ConfigurationError(REFERENCE_AND_LATENCY)
            if self.video and self.layout != "vectorized":
                raise ConfigurationError(
                    "video renders every control step beneath the chunk executor, which a latency budget "
                    "(deferred tails) runs without; use latency_steps=0 for videos",
                    settings=("video", "latency_steps"),
                )

    @property
    def replans(self) -> bool:
        """Whether a replanning rule cuts prefixes short (a radius threshold or a context monitor)."""
        return self.replan_threshold is not None or self.replan_monitor is not None

    def for_suite(self, suite) -> CollectConfig:
        """This config with the suite's defaults filled in."""
        from fabrivla_rl.envs.rendering import DEFAULT_PRESET

        suite = get_suite(suite)
        return replace(
            self,
            n_exec=suite.embodiment.n_exec if self.n_exec is None else self.n_exec,
            cameras=suite.cameras if self.cameras is None else tuple(self.cameras),
            max_episode_steps=suite.embodiment.horizon if self.max_episode_steps is None else self.max_episode_steps,
            render_preset=self.render_preset or DEFAULT_PRESET,
        )

    def identity(self) -> dict:
        d = asdict(self)
        out = {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in d.items()
            if k in ("n_exec", "cameras", "image_size", "max_episode_steps", "policy", "render_preset")
        }
        if self.reference_fraction:  # runs without them keep the identity they always had
            out["reference_fraction"] = self.reference_fraction
        if self.drawn_window:
            out["drawn"] = {"window": self.drawn_window, "stop": self.stop_at_drawn}
        if self.replan_threshold is not None:
            out["replan"] = {"threshold": self.replan_threshold, "steps": self.replan_steps}
        if self.replan_monitor is not None:
            from fabrivla_rl.data.atomic import directory_digest

            out["replan"] = {"monitor": directory_digest(Path(self.replan_monitor))[:16], "steps": self.replan_steps}
        if self.latency_steps:  # concurrent is not identity: it changes wall time only
            out["latency_steps"] = self.latency_steps
        return out

    @classmethod
    def from_identity(cls, identity: dict, **overrides) -> CollectConfig:
        """The config a run with this :meth:`identity` (its ``run.json`` settings) was collected with.

        A context-monitor rule is kept in the identity as a digest only: it cannot be rebuilt.

        Examples:
            >>> config = CollectConfig(image_size=64, replan_threshold=0.3, replan_steps=2).for_suite("mt50")
            >>> CollectConfig.from_identity(config.identity()) == config
            True
        """
        if "monitor" in identity.get("replan", {}):
            raise ConfigurationError("a run with a context-monitor replanning rule records the monitor's digest only")
        fields = {k: identity[k] for k in ("n_exec", "image_size", "max_episode_steps", "policy", "render_preset")}
        fields["cameras"] = tuple(identity["cameras"])
        fields["reference_fraction"] = identity.get("reference_fraction", 0.0)
        if "drawn" in identity:
            fields |= {"drawn_window": identity["drawn"]["window"], "stop_at_drawn": identity["drawn"]["stop"]}
        if "replan" in identity:
            fields |= {"replan_threshold": identity["replan"]["threshold"], "replan_steps": identity["replan"]["steps"]}
        fields["latency_steps"] = identity.get("latency_steps", 0)
        return cls(**(fields | overrides))

    def policy_source(self, policy, factory) -> tuple:
        """``(policy, factory)`` with the replanning rule appended when this run replans, and the
        latency offset put where the prefix is made (before JCAC) when it has a latency budget."""
        if self.latency_steps:
            from fabrivla_rl.policies.latency import LatencyFactory, with_latency

            args = (self.latency_steps, self.n_exec)
            return (
                None if policy is None else with_latency(policy, *args),
                None if factory is None else LatencyFactory(factory, *args),
            )
        if not self.replans:
            return policy, factory
        from fabrivla_rl.policies.replanning import ReplanningFactory, with_replanning

        args = (self.replan_threshold, self.n_exec, self.replan_steps, self.replan_monitor)
        return (
            None if policy is None else with_replanning(policy, *args),
            None if factory is None else ReplanningFactory(factory, *args),
        )

    def video_rate(self, suite) -> float:
        """Frames per second of the episode videos: ``video_fps``, else the suite's control rate, else 10."""
        if self.video_fps is not None:
            return float(self.video_fps)
        if suite is not None:
            from fabrivla_rl.envs.suite import get_suite

            hz = get_suite(suite).embodiment.control_hz
            if hz:
                return float(hz)
        return 10.0

    def env_kwargs(self) -> dict:
        """Keyword arguments of the suite env (settings left to the suite are left out)."""
        kwargs = {
            "cameras": None if self.cameras is None else tuple(self.cameras),
            "image_size": (self.image_size, self.image_size),
            "max_episode_steps": self.max_episode_steps,
            "render_preset": self.render_preset,
        }
        return {k: v for k, v in kwargs.items() if v is not None}
