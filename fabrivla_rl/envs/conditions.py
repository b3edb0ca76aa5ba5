"""Named run conditions: which transforms sit around the executor for an episode.

A condition is a string a run plan can carry and a spawned worker can rebuild:
``"nominal"`` (no transforms) or ``"<name>@<argument>"`` for a registered factory.
Each factory returns ``(control_step_transforms, decision_transforms)`` in the order of
the executor contract (see :mod:`fabrivla_rl.envs.executor`). Perturbations register
themselves here with :func:`register_condition`.

Built in besides ``nominal``, for testing how pipelines survive failures: ``fault@<k>``
raises inside the simulator step at control step ``k`` of every episode; ``crash@<k>``
kills the process there (as a segfaulting simulator would).
"""

from __future__ import annotations

import os
from collections.abc import Callable

from tensordict import TensorDictBase
from torchrl.envs import Transform

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError

ConditionFactory = Callable[[str | None], tuple[list[Transform], list[Transform]]]
_REGISTRY: dict[str, ConditionFactory] = {}


def register_condition(name: str, factory: ConditionFactory) -> None:
    if "@" in name:
        raise ConfigurationError(f"condition names cannot contain '@': {name!r}")
    _REGISTRY[name] = factory


def _split(condition: str) -> tuple[str, str | None]:
    name, _, argument = condition.partition("@")
    return name, (argument or None)


def check_condition(condition: str) -> str:
    """Return ``condition`` if it names a registered condition (and its argument parses)."""
    condition_transforms(condition)
    return condition


def condition_transforms(condition: str) -> tuple[list[Transform], list[Transform]]:
    name, argument = _split(condition)
    if name not in _REGISTRY:
        raise ConfigurationError(f"unknown condition '{condition}'; known: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name](argument)


class InjectedFault(RuntimeError):
    """Raised by :class:`FaultInjection`; stands in for a simulator crash."""


class FaultInjection(Transform):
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


register_condition("nominal", _nominal)
register_condition("fault", lambda argument: ([FaultInjection(_at_step("fault", argument))], []))
register_condition("crash", lambda argument: ([ProcessCrash(_at_step("crash", argument))], []))

__all__ = ["FaultInjection", "InjectedFault", "ProcessCrash", "check_condition", "condition_transforms", "register_condition"]
