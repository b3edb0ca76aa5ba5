"""Building and checking run plans against their suite.

A plan is tasks x splits x episodes x conditions of one suite, enumerated task-major so
that a worker claiming items in order mostly stays on one task (and keeps its simulator
warm). Each item fixes everything that determines its episode: the suite, the layout id,
the condition and the noise seed of its policy queries. Which worker runs it does not
matter, so buffers are identical for any number of workers.

Noise is seeded per (episode, decision) by :func:`decision_noise_seed`. The episode part
depends on (task, layout) but not on the condition, so the nominal and the perturbed runs
of one layout see the same sampling noise (common random numbers for paired studies).
"""

from __future__ import annotations

from collections.abc import Sequence

from fabrivla_rl.data.plan import PlanItem, RunPlan
from fabrivla_rl.envs.conditions import check_condition
from fabrivla_rl.envs.suite import get_suite
from fabrivla_rl.errors import ConfigurationError, DataError

_NOISE_MODULUS = 2**62


def decision_noise_seed(episode_noise_seed: int, decision: int) -> int:
    """The seed of the policy's sampling noise at one decision of one episode."""
    return (episode_noise_seed * 1_000_003 + decision) % _NOISE_MODULUS


def build_plan(
    suite: str,
    tasks: Sequence[str] | str,
    episodes: int,
    *,
    splits: Sequence[str] = ("eval",),
    conditions: Sequence[str] = ("nominal",),
    first_episode: int = 0,
    rollouts: int = 1,
) -> RunPlan:
    """tasks x splits x episodes x conditions x rollouts of ``suite``, task-major.

    ``rollouts`` > 1 repeats each (task, layout, condition) with different policy noise
    seeds, so that outcomes can be compared within one configuration.

    Examples:
        >>> plan = build_plan("mt50", ["reach-v3"], 2, conditions=["nominal", "fault@3"])
        >>> [(it.task, it.seed, it.condition) for it in plan][:2]
        [('reach-v3', 140000, 'nominal'), ('reach-v3', 140000, 'fault@3')]
    """
    table = get_suite(suite)
    if episodes < 1:
        raise ConfigurationError(f"episodes per task must be >= 1, got {episodes}")
    if rollouts < 1:
        raise ConfigurationError(f"rollouts per configuration must be >= 1, got {rollouts}")
    if not tasks:
        raise ConfigurationError("the plan needs at least one task")
    tasks = table.resolve_tasks(tasks)
    conditions = [check_condition(c, table) for c in conditions]
    items = []
    for task in tasks:
        for split in splits:
            layouts = table.layouts.split(split)
            for episode in range(first_episode, first_episode + episodes):
                for condition in conditions:
                    seed = layouts.seed(episode)
                    for rollout in range(rollouts):
                        items.append(
                            PlanItem(len(items), suite, task, layouts.split, episode, seed, condition, rollout)
                        )
    return RunPlan(items)


def check_plan(plan: RunPlan) -> RunPlan:
    """``plan`` if its suite, tasks, layouts and conditions are valid, else a :class:`DataError`."""
    if not len(plan):
        raise DataError("the plan is empty")
    suite = get_suite(plan.suite)
    for it in plan:
        try:
            suite.check_task(it.task)
            check_condition(it.condition, suite)
        except ConfigurationError as err:
            raise DataError(f"plan item {it.item}: {err}") from None
        if it.seed != suite.layouts.seed(it.split, it.episode):
            raise DataError(f"plan item {it.item} has seed {it.seed}, not episode {it.episode} of {it.split}")
    return plan


__all__ = ["PlanItem", "RunPlan", "build_plan", "check_plan", "decision_noise_seed"]
