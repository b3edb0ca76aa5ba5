"""Radius-triggered replanning: run a shorter prefix when JCAC says the query is uncertain.

The paper's replanning rules driven by the frozen threshold left clean MT50 success at its
fixed-H5 level, so it attaches no control rule. This one is measured instead
(``fabrivla-rl study closed-loop-coverage``): after each query, if the decision's largest
JCAC radius exceeds a threshold frozen on a development run, only the first
``short_steps`` actions of the prefix run before the policy is queried again; otherwise
all H_e do. With an infinite threshold it is fixed-H_e execution, exactly.

The second trigger (:class:`ContextTriggeredReplanning`) needs no JCAC radius: a query whose
context the kNN monitor (:mod:`fabrivla_rl.policies.context_shift`) flags as far from the
scale-fit contexts runs the short prefix. A radius threshold frozen as a quantile of a run's
radii is the same rule for every q̂ of one head (q̂ scales all radii alike), so re-calibrating
the set does not change radius-triggered replanning; the context flag is another signal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError

MAX_RADIUS_KEY = (keys.JCAC_KEY, "max_radius")


class RadiusTriggeredReplanning(TensorDictModuleBase):
    """Writes ``prefix_length``: ``short_steps`` where JCAC's max radius exceeds ``threshold``, else H_e.

    Appended after the policy and its JCAC module; the chunk executor must run variable-length
    prefixes (``CollectConfig(replan_threshold=...)`` sets both up).

    Examples:
        >>> rule = RadiusTriggeredReplanning(threshold=0.5, n_exec=5, short_steps=1)
        >>> td = TensorDict({("jcac", "max_radius"): torch.tensor([0.2, 0.9])}, batch_size=[2])
        >>> rule(td)["prefix_length"].tolist()
        [5, 1]
    """

    in_keys = [MAX_RADIUS_KEY]
    out_keys = [keys.PREFIX_LENGTH_KEY]

    def __init__(self, threshold: float, n_exec: int, short_steps: int = 1):
        super().__init__()
        threshold = float(threshold)
        if math.isnan(threshold) or threshold < 0:
            raise ConfigurationError(f"the replanning threshold must be a radius >= 0 (or inf), got {threshold}")
        if not 1 <= int(short_steps) < int(n_exec):
            raise ConfigurationError(
                f"replanning runs 1..H_e-1 = 1..{int(n_exec) - 1} steps of an uncertain prefix, got {short_steps}"
            )
        self.threshold, self.n_exec, self.short_steps = threshold, int(n_exec), int(short_steps)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        radius = tensordict.get(MAX_RADIUS_KEY, None)
        if radius is None:
            raise ConfigurationError(
                "radius-triggered replanning needs JCAC's radius: attach a JCAC calibration (jcac)"
            )
        length = torch.where(radius > self.threshold, self.short_steps, self.n_exec).to(torch.int64)
        tensordict.set(keys.PREFIX_LENGTH_KEY, length)
        return tensordict


class ContextTriggeredReplanning(TensorDictModuleBase):
    """Writes ``prefix_length``: ``short_steps`` where the context monitor flags the query, else H_e.

    Examples:
        >>> rule = ContextTriggeredReplanning("artifacts/jcac_mt10_v3_mw312/context_shift", n_exec=5)  # doctest: +SKIP
        >>> rule(td)["prefix_length"]  # 1 where the kNN score exceeds the monitor's threshold  # doctest: +SKIP
    """

    in_keys = [keys.POLICY_CONTEXT_KEY]
    out_keys = [keys.PREFIX_LENGTH_KEY]

    def __init__(self, monitor: str, n_exec: int, short_steps: int = 1):
        from fabrivla_rl.policies.context_shift import ContextShiftMonitor

        super().__init__()
        if not 1 <= int(short_steps) < int(n_exec):
            raise ConfigurationError(
                f"replanning runs 1..H_e-1 = 1..{int(n_exec) - 1} steps of an uncertain prefix, got {short_steps}"
            )
        self.monitor, self.n_exec, self.short_steps = ContextShiftMonitor.load(monitor), int(n_exec), int(short_steps)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        context = tensordict.get(keys.POLICY_CONTEXT_KEY, None)
        if context is None:
            raise ConfigurationError("context-triggered replanning needs a learned policy's context")
        _, flags = self.monitor.flag(context.reshape(-1, context.shape[-1]))
        flagged = torch.from_numpy(flags).reshape(context.shape[:-1])
        tensordict.set(keys.PREFIX_LENGTH_KEY, torch.where(flagged, self.short_steps, self.n_exec).to(torch.int64))
        return tensordict


def with_replanning(policy, threshold: float, n_exec: int, short_steps: int = 1, monitor: str | None = None):
    """``policy`` followed by the replanning rule: the radius one (JCAC attached), or the context flag of ``monitor``."""
    if monitor is not None:
        return TensorDictSequential(policy, ContextTriggeredReplanning(monitor, n_exec, short_steps))
    return TensorDictSequential(policy, RadiusTriggeredReplanning(threshold, n_exec, short_steps))


@dataclass(frozen=True)
class ReplanningFactory:
    """A picklable factory of ``with_replanning(build(), ...)``, for worker processes."""

    build: object
    threshold: float | None
    n_exec: int
    short_steps: int = 1
    monitor: str | None = None

    def __call__(self):
        return with_replanning(self.build(), self.threshold, self.n_exec, self.short_steps, self.monitor)


__all__ = ["ContextTriggeredReplanning", "RadiusTriggeredReplanning", "ReplanningFactory", "with_replanning"]
