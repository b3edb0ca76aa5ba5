"""Named run conditions: which transforms sit around the executor for an episode.

A condition is a string a run plan carries and any worker rebuilds from the string
alone: ``"<name>"`` or ``"<name>@<argument>"``, where ``<name>`` is a key of the explicit
table :data:`CONDITIONS` or a ``"package.module:factory"`` reference to a factory defined
anywhere importable (nothing is registered at import time, so a spawned or remote worker
needs no import side effect). A factory takes the argument string (or ``None``) and
returns ``(control_step_transforms, decision_transforms)`` in the order of the executor
contract (see :mod:`fabrivla_rl.envs.executor`).

Built in besides ``nominal``: the perturbations of the stress study
(:mod:`fabrivla_rl.envs.perturbations`: ``brightness@<factor>``, ``state-noise@<std>``,
``delay@<steps>``, ``xyz-scale@<factor>``, ``displace@<step>:<dx>:<dy>``), the scene
settings of suites that declare them (``lighting@<preset>``, ``layout@<variant>``: the
episode is run in that scene, see :class:`SceneSetting`) and, for testing
how pipelines survive failures, ``fault@<k>`` (raises inside the simulator step at control
step ``k`` of every episode) and ``crash@<k>`` (kills the process there, as a segfaulting
simulator would). Arguments are separated by ``:`` only: run commands split condition
lists on commas.

Conditions stack with ``+`` (``delay@1+brightness@0.6``): the parts' transforms are
composed in the order written, from the simulator outwards: the first part's control-step
transforms sit nearest the simulator, and its decision transforms nearest the executor.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable

from tensordict import TensorDictBase
from torchrl.envs import Transform

from fabrivla_rl import keys
from fabrivla_rl.envs.cloning import Stateless
from fabrivla_rl.errors import ConfigurationError

ConditionFactory = Callable[[str | None], tuple[list[Transform], list[Transform]]]


def _split(condition: str) -> tuple[str, str | None]:
    name, _, argument = condition.partition("@")
    return name, (argument or None)


def check_condition(condition: str, suite=None) -> str:
    """Return ``condition`` if it names a registered condition (and its argument parses).

    With a ``suite``, scene settings are checked against the ones it declares.
    """
    _, decision = condition_transforms(condition)
    if suite is not None:
        from fabrivla_rl.envs.suite import get_suite

        for t in decision:
            if isinstance(t, SceneSetting):
                for value in t.values:
                    get_suite(suite).check_scene_setting(t.setting, value)
    return condition


def condition_factory(name: str) -> ConditionFactory:
    """The factory of a built-in condition name or of a ``module:factory`` reference."""
    if name in CONDITIONS:
        return CONDITIONS[name]
    if ":" in name:
        from fabrivla_rl.envs.suite import load_reference

        return load_reference(name, "condition factory")
    raise ConfigurationError(
        f"unknown condition '{name}'; built in: {', '.join(sorted(CONDITIONS))} (or give 'package.module:factory')"
    )


def condition_transforms(condition: str) -> tuple[list[Transform], list[Transform]]:
    """``(control_step_transforms, decision_transforms)`` of a condition string (``+`` stacks parts)."""
    parts = condition.split("+")
    if len(parts) > 1 and any(_split(p)[0] == "nominal" for p in parts):
        raise ConfigurationError(f"'{condition}': nominal cannot be stacked with other conditions")
    if len({_split(p)[0] for p in parts}) < len(parts):
        raise ConfigurationError(f"'{condition}' names a condition twice")
    control, decision = [], []
    for part in parts:
        name, argument = _split(part)
        c, d = condition_factory(name)(argument)
        control += list(c)
        decision += list(d)
    return control, decision


def perturbs_dynamics(condition: str) -> bool:
    """Whether ``condition`` acts at control steps (the dynamics), not only on what the policy sees."""
    return bool(condition_transforms(condition)[0])


class InjectedFault(RuntimeError):
    """Raised by :class:`FaultInjection`; stands in for a simulator crash."""


class FaultInjection(Stateless, Transform):
    """A control-step transform that raises once the episode reaches control step ``at_step``."""

    def __init__(self, at_step: int):
        super().__init__(in_keys=[], out_keys=[])
        self.at_step = int(at_step)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        step = int(next_tensordict.get(keys.STEP_COUNT_KEY))
        if step >= self.at_step:
            raise InjectedFault(f"injected fault at control step {step}")
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset


class ProcessCrash(FaultInjection):
    """Like :class:`FaultInjection`, but the process dies (exit status 70) instead of raising."""

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if int(next_tensordict.get(keys.STEP_COUNT_KEY)) >= self.at_step:
            os._exit(70)
        return next_tensordict


class SceneSetting(Stateless, Transform):
    """Runs every episode of its env in one scene setting (a lighting preset, a layout variant).

    Before each reset it asks the base env to use ``setting=value`` for that episode
    (``request_scene``, which suites with scene settings implement; see
    :attr:`~fabrivla_rl.envs.suite.Suite.scene_settings`). Nothing happens at steps.

    Examples:
        >>> env = make_decision_env("d1t", "cube_to_tray", decision_transforms=[SceneSetting("lighting", "night")])
        >>> env.reset(); env.base_env.scene["lighting"]
        'night'
    """

    def __init__(self, setting: str, value: str):
        super().__init__(in_keys=[], out_keys=[])
        self.setting, self.value = setting, value
        self.values = tuple(value.split("|"))  # "day|night": a mix, by episode seed

    def value_for(self, seed: int | None) -> str:
        """The setting's value for the episode with layout seed ``seed``: ``values[seed % n]`` for a
        mix (``lighting@day|night``, the rule of ``collect-demos --scene``), else the one value."""
        if len(self.values) == 1:
            return self.values[0]
        if seed is None:
            raise ConfigurationError(
                f"'{self.setting}@{self.value}' picks its value by episode seed; the reset carries none"
            )
        return self.values[int(seed) % len(self.values)]

    def request(self, base, seed: int | None) -> None:
        """Ask ``base`` (a suite env with scene settings) for this setting in its next episode."""
        request = getattr(base, "request_scene", None)
        if request is None:
            raise ConfigurationError(
                f"{type(base).__name__} has no scene settings: '{self.setting}@{self.value}' "
                "does not apply to its suite"
            )
        request(**{self.setting: self.value_for(seed)})

    def _reset_env_preprocess(self, tensordict):
        seed = None if tensordict is None else tensordict.get(keys.EPISODE_SEED_KEY, None)
        self.request(self.container.base_env, seed)
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset


def _scene(setting: str):
    def factory(argument: str | None):
        if not argument:
            raise ConfigurationError(
                f"{setting}@<value> needs a value, e.g. {setting}@{'night' if setting == 'lighting' else 'obstacle'}"
            )
        return [], [SceneSetting(setting, argument)]

    return factory


def _nominal(argument: str | None):
    if argument is not None:
        raise ConfigurationError("the nominal condition takes no argument")
    return [], []


def _at_step(name: str, argument: str | None) -> int:
    try:
        step = int(argument)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name}@<k> needs an integer control step, got {argument!r}") from None
    if step < 1:
        raise ConfigurationError(f"{name}@<k> needs k >= 1, got {step}")
    return step


def _fault(argument: str | None):
    return [FaultInjection(_at_step("fault", argument))], []


def _crash(argument: str | None):
    return [ProcessCrash(_at_step("crash", argument))], []


def _numbers(name: str, argument: str | None, count: int, kinds) -> list:
    """``count`` ``:``-separated numbers of types ``kinds``, or a clear error naming the form."""
    parts = [] if argument is None else argument.split(":")
    form = ":".join(k.__name__ for k in kinds)
    try:
        if len(parts) != count:
            raise ValueError
        values = [kind(p) for kind, p in zip(kinds, parts)]
    except ValueError:
        raise ConfigurationError(f"{name}@<{form}> needs {count} argument(s), got {argument!r}") from None
    if not all(math.isfinite(v) for v in values):  # a NaN would reach the simulator
        raise ConfigurationError(f"{name}@<{form}> needs finite numbers, got {argument!r}")
    return values


def _brightness(argument):
    from fabrivla_rl.envs.perturbations import Brightness

    return [], [Brightness(*_numbers("brightness", argument, 1, [float]))]


def _state_noise(argument):
    from fabrivla_rl.envs.perturbations import StateNoise

    return [], [StateNoise(*_numbers("state-noise", argument, 1, [float]))]


def _delay(argument):
    from fabrivla_rl.envs.perturbations import ActionDelay

    return [ActionDelay(*_numbers("delay", argument, 1, [int]))], []


def _xyz_scale(argument):
    from fabrivla_rl.envs.perturbations import ActionScale

    return [ActionScale(*_numbers("xyz-scale", argument, 1, [float]))], []


def _displace(argument):
    from fabrivla_rl.envs.perturbations import ObjectDisplacement

    return [ObjectDisplacement(*_numbers("displace", argument, 3, [int, float, float]))], []


#: The built-in conditions; a condition defined elsewhere is named by its ``module:factory``.
CONDITIONS: dict[str, ConditionFactory] = {
    "nominal": _nominal,
    "brightness": _brightness,
    "state-noise": _state_noise,
    "delay": _delay,
    "xyz-scale": _xyz_scale,
    "displace": _displace,
    "lighting": _scene("lighting"),
    "layout": _scene("layout"),
    "fault": _fault,
    "crash": _crash,
}

__all__ = [
    "CONDITIONS",
    "FaultInjection",
    "InjectedFault",
    "ProcessCrash",
    "SceneSetting",
    "check_condition",
    "condition_factory",
    "condition_transforms",
    "perturbs_dynamics",
]
