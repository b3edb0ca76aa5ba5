"""The suite protocol: what a simulated benchmark declares so the whole pipeline can run it.

A suite is one folder under :mod:`fabrivla_rl.envs.suites` (or any importable module)
exposing a :class:`Suite`: its tasks and task groups, one instruction per task, the
embodiment (robot name, action and state widths, default H_e and horizon), its layouts per split, and *references* (``"module:attribute"``) to
its env class and scripted expert. References are imported only when an env or expert
is built, so reading a suite's task table never loads its simulator.

Suites are named by a **reference**: a registered name (:data:`SUITES`) or
``"package.module:ATTRIBUTE"``. Plans record the reference, so a spawned or remote
worker rebuilds the suite from the plan alone.

The env contract (what ``make_env(task, ...)`` must return): an unbatched TorchRL
``EnvBase`` with the canonical keys of :mod:`fabrivla_rl.keys` —
``("observation", "state")``, ``("observation", "image", <camera>)`` (uint8
``(3, H, W)``, on steps that render), ``language_instruction``, ``success``,
``step_count``, ``done``/``terminated``/``truncated``; ``episode_seed`` as a *state* key
(the layout id: a seed for sampled layouts, an index into the fixed initial states
otherwise) that ``reset`` reads; ``("privileged", "observation")`` if it has a scripted
expert. Optional: ``executed_action`` (else :class:`~fabrivla_rl.envs.executor.RecordExecutedAction`
derives it from the action spec), honouring ``render_request=False``, and the lean
:class:`~fabrivla_rl.envs.executor.ControlStepEnv` protocol.

Examples:
    >>> from fabrivla_rl.envs import get_suite
    >>> suite = get_suite("mt50")           # loads no simulator
    >>> len(suite.tasks), suite.embodiment.action_dim, suite.layouts.seed("eval", 0)
    (50, 4, 140000)
    >>> env = suite.make_env("reach-v3", cameras=("corner2",), image_size=(64, 64))  # imports metaworld
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field

from fabrivla_rl.envs.seeds import SeedRange
from fabrivla_rl.errors import ConfigurationError

#: Registered suites: name -> reference of the module attribute holding its :class:`Suite`.
SUITES: dict[str, str] = {
    "mt50": "fabrivla_rl.envs.suites.mt50:SUITE",
    "libero": "fabrivla_rl.envs.suites.libero:LIBERO",
    "libero-safety": "fabrivla_rl.envs.suites.libero:LIBERO_SAFETY",
    "d1t": "fabrivla_rl.envs.suites.d1t:SUITE",
    "maniskill": "fabrivla_rl.envs.suites.maniskill:SUITE",
}
#: The suite that commands and configs use when none is named.
DEFAULT_SUITE = "mt50"


def load_reference(reference: str, what: str = "object"):
    """The attribute named by ``"package.module:attribute"``; a clear error if it cannot be imported."""
    module, sep, attribute = reference.partition(":")
    if not sep or not module or not attribute:
        raise ConfigurationError(f"a {what} reference looks like 'package.module:attribute', got {reference!r}")
    try:
        return getattr(importlib.import_module(module), attribute)
    except ImportError as err:
        raise ConfigurationError(f"cannot import the {what} {reference!r}: {err}") from err
    except AttributeError:
        raise ConfigurationError(f"module {module!r} has no {what} {attribute!r}") from None


@dataclass(frozen=True)
class Embodiment:
    """The robot a suite drives: widths of its action and state, default execution settings."""

    name: str
    action_dim: int  # d
    state_dim: int  # proprioceptive state entries
    n_exec: int  # default executed horizon H_e
    horizon: int  # default episode horizon (control steps)
    control_hz: float | None = None  # control steps per simulated second (videos play at it)


@dataclass(frozen=True)
class Layouts:
    """Initial layouts per split, as disjoint id ranges.

    ``kind="sampled"``: ids are seeds of a layout generator (any number per split).
    ``kind="fixed"``: ids index a fixed list of ``count`` initial states per task (as LIBERO
    ships them); the ranges must lie inside it. Episode ``i`` of a split has id ``start + i``.
    """

    kind: str
    ranges: Mapping[str, SeedRange]
    count: int | None = None  # size of the fixed list (kind="fixed")

    def __post_init__(self):
        if self.kind not in ("sampled", "fixed"):
            raise ConfigurationError(f"layout kind must be 'sampled' or 'fixed', got {self.kind!r}")
        spans = sorted((r.start, r.stop, name) for name, r in self.ranges.items())
        for (_, stop, a), (start, _, b) in zip(spans, spans[1:]):
            if start < stop:
                raise ConfigurationError(f"layout splits {a} and {b} overlap")
        if self.kind == "fixed" and (self.count is None or any(r.stop > self.count for r in self.ranges.values())):
            raise ConfigurationError(f"fixed layouts need every split inside 0..{self.count}")

    def split(self, split: str) -> SeedRange:
        name = split.replace("-", "_")
        if name not in self.ranges:
            raise ConfigurationError(f"unknown split '{split}'; choose one of {', '.join(self.ranges)}")
        return self.ranges[name]

    def seed(self, split: str, episode: int) -> int:
        """The layout id of episode ``episode`` of ``split``."""
        return self.split(split).seed(episode)

    def split_of(self, seed: int) -> str:
        for r in self.ranges.values():
            if seed in r:
                return r.split
        raise ConfigurationError(f"layout {seed} lies in no split")


@dataclass(frozen=True)
class Suite:
    """A benchmark suite: task table, embodiment, layouts and lazy references to its env and expert."""

    name: str
    tasks: tuple[str, ...]
    groups: Mapping[str, tuple[str, ...]]  # task groups, e.g. MT50's difficulty tiers
    instructions: Mapping[str, str]
    embodiment: Embodiment
    layouts: Layouts
    cameras: tuple[str, ...]  # default cameras
    env: str  # reference of the env class: (task, *, cameras, image_size, max_episode_steps) -> EnvBase
    expert: str | None = None  # reference of the scripted expert class: (task) -> .act(privileged) -> action
    group_average: str = "mean of the task-group scores"  # how the suite's headline number is formed
    reference_results: Mapping[str, tuple[float, ...]] = field(default_factory=dict)  # published, per group (%)
    description: str = ""
    task_sets: Mapping[str, tuple[str, ...]] = field(default_factory=dict)  # named selections (e.g. MT10), not scored
    #: Scene settings its env accepts per episode (``env.request_scene(setting=value)``): the
    #: values of each, e.g. ``{"lighting": ("day", "night")}``. The ``<setting>@<value>`` run
    #: conditions (:mod:`fabrivla_rl.envs.conditions`) are checked against this table.
    scene_settings: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    #: Reference of a *batched* env class for simulators that run many sub-envs in one object
    #: (ManiSkill's GPU simulation): ``(task, *, num_envs, cameras, image_size, max_episode_steps,
    #: render_preset) ->`` a :class:`~fabrivla_rl.collectors.vectorized.VectorControlEnv`. Suites that
    #: give one can run on the ``vectorized`` collector backend (one plan item per sub-env slot).
    vector_env: str | None = None

    def __post_init__(self):
        missing = [t for t in self.tasks if t not in self.instructions]
        grouped = [t for g in self.groups.values() for t in g]
        if missing or sorted(grouped) != sorted(self.tasks):
            raise ConfigurationError(f"suite {self.name}: every task needs one instruction and one group")
        unknown = [t for ts in self.task_sets.values() for t in ts if t not in self.instructions]
        if unknown or set(self.task_sets) & set(self.groups):
            raise ConfigurationError(f"suite {self.name}: task sets must name its tasks and differ from its groups")

    # -- task table ------------------------------------------------------------
    def check_task(self, name: str) -> str:
        """``name`` if it is a task of this suite, else an error naming the closest ones."""
        if name in self.instructions:
            return name
        close = difflib.get_close_matches(name, self.tasks, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else f"; run 'fabrivla-rl tasks --suite {self.name}'"
        raise ConfigurationError(f"unknown {self.description or self.name} task '{name}'{hint}")

    def resolve_tasks(self, spec: str | list[str]) -> list[str]:
        """Expand a comma list of task names, group names, task-set names (e.g. ``mt10``) and ``all``."""
        items = spec.split(",") if isinstance(spec, str) else list(spec)
        out: list[str] = []
        for item in (s.strip() for s in items):
            if not item:
                continue
            if item == "all":
                out.extend(self.tasks)
            elif item.replace("-", "_") in self.groups:
                out.extend(self.groups[item.replace("-", "_")])
            elif item in self.task_sets:
                out.extend(self.task_sets[item])
            else:
                out.append(self.check_task(item))
        if not out:
            raise ConfigurationError("no tasks given")
        return list(dict.fromkeys(out))

    def task_index(self, task: str) -> int:
        return self.tasks.index(self.check_task(task))

    def check_scene_setting(self, setting: str, value: str) -> None:
        """A clear error unless this suite's env accepts ``setting=value`` per episode."""
        if setting not in self.scene_settings:
            has = f"it has {', '.join(self.scene_settings)}" if self.scene_settings else "it has none"
            raise ConfigurationError(f"suite {self.name} has no scene setting '{setting}' ({has})")
        if value not in self.scene_settings[setting]:
            raise ConfigurationError(
                f"unknown {setting} '{value}' for suite {self.name}; choose one of "
                f"{', '.join(self.scene_settings[setting])}"
            )

    def group_of(self, task: str) -> str:
        return next(g for g, tasks in self.groups.items() if task in tasks)

    # -- simulator (imported only here) -----------------------------------------
    def make_env(self, task: str, **kwargs):
        """One task's base env (see the env contract in the module docstring)."""
        cls = load_reference(self.env, "env")
        return cls(self.check_task(task), **kwargs)

    def make_vector_env(self, task: str, num_envs: int, **kwargs):
        """One task's batched env of ``num_envs`` sub-envs (suites with a ``vector_env`` only)."""
        if self.vector_env is None:
            raise ConfigurationError(
                f"suite {self.name} has no batched simulator; the vectorized backend needs one "
                "(use the batched or per-env layout)"
            )
        return load_reference(self.vector_env, "batched env")(self.check_task(task), num_envs=num_envs, **kwargs)

    def make_expert(self, task: str):
        if self.expert is None:
            raise ConfigurationError(f"suite {self.name} has no scripted expert")
        return load_reference(self.expert, "expert")(self.check_task(task))


def get_suite(reference: str | Suite) -> Suite:
    """The suite of a registered name (``"mt50"``) or a ``"module:attribute"`` reference."""
    if isinstance(reference, Suite):
        return reference
    if reference in SUITES:
        return load_reference(SUITES[reference], "suite")
    if ":" not in str(reference):
        raise ConfigurationError(
            f"unknown suite '{reference}'; registered: {', '.join(SUITES)} (or give 'package.module:ATTRIBUTE')"
        )
    suite = load_reference(reference, "suite")
    if not isinstance(suite, Suite):
        raise ConfigurationError(f"{reference} is not a Suite")
    return suite
