"""The D1-T deployment study (§5.5, Table 4): a context-shift score on a frozen policy, clean vs obstacle.

One frozen policy + JCAC artifact + context-shift monitor (fit on the scale-fit split's
contexts, thresholded at the calibration split's finite-sample conformal quantile: what
``fabrivla-rl jcac-study`` writes to ``<jcac dir>/context_shift``), run on the ``d1t`` suite:
``episodes`` trials of the clean layout and as many of the obstacle layout, both under the
night lighting the policy never saw, plus reference trials (default: the clean layout in
daylight, the training scene) that show how far the lighting alone moves the score. The
diagnostic is logging only: nothing changes an executed action.

The plan (``"study": "d1t"``) is declared and locked like the stress study's
(:func:`fabrivla_rl.pipelines.stress.declare`); the lock also holds the monitor's digest
(:meth:`D1TDeploymentPlan.artifact_fingerprints`).
The trials go into one resumable run buffer (``<out>/run``); the report is
:func:`fabrivla_rl.studies.d1t_deployment.d1t_report`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.pipelines.declared import lock_and_load
from fabrivla_rl.pipelines.stress import StressPlan


@dataclass(frozen=True)
class D1TDeploymentPlan(StressPlan):
    """A declared D1-T deployment study.

    Examples:
        >>> plan = D1TDeploymentPlan("docs/d1t_deployment", "docs/d1t_policy/checkpoint",
        ...                          "docs/d1t_policy/jcac/calibration_transformer.json")
        >>> plan.layouts()
        {'clean': 'lighting@night', 'obstacle': 'lighting@night+layout@obstacle', 'reference: nominal': 'nominal'}
    """

    STUDY: ClassVar[str] = "d1t"

    tasks: str = "cube_to_tray"
    episodes: int = 10  # trials per layout (the paper: 10)
    split: str = "test"
    clean: str = "lighting@night"
    obstacle: str = "lighting@night+layout@obstacle"
    reference: tuple[str, ...] = ("nominal",)  # more trials, outside the comparison (day, clean: the training scene)
    context_monitor: str = "docs/d1t_policy/jcac/context_shift"
    coverage_episodes: int = 0
    conditions: tuple[str, ...] = ()  # derived: clean, obstacle, then the references

    def __post_init__(self):
        from fabrivla_rl.envs.conditions import check_condition

        object.__setattr__(self, "reference", tuple(self.reference))
        conditions = (self.clean, self.obstacle, *self.reference)
        if len(set(conditions)) < len(conditions):
            raise ConfigurationError(
                f"the clean, obstacle and reference conditions must differ, got {list(conditions)}"
            )
        object.__setattr__(self, "conditions", conditions)
        if self.episodes < 1:
            raise ConfigurationError(f"trials per layout must be >= 1, got {self.episodes}")
        for condition in conditions:
            check_condition(condition, "d1t")

    def artifact_fingerprints(self) -> dict[str, str]:
        return {"context_monitor": monitor_digest(self.context_monitor)}

    def layouts(self) -> dict[str, str]:
        """Row label -> condition, in report order."""
        return {"clean": self.clean, "obstacle": self.obstacle, **{f"reference: {c}": c for c in self.reference}}

    def to_dict(self) -> dict:
        d = super().to_dict()
        d["reference"] = list(self.reference)
        return d

    @classmethod
    def load(cls, path, data: dict | None = None) -> D1TDeploymentPlan:
        from fabrivla_rl.pipelines.declared import read_plan_file

        data = dict(read_plan_file(path) if data is None else data)
        data.pop("conditions", None)  # derived from clean / obstacle / reference
        data["reference"] = tuple(data.get("reference", cls.reference))
        study = data.pop("study", cls.STUDY)
        if study != cls.STUDY:
            raise ConfigurationError(f"{path} declares a '{study}' study, not a '{cls.STUDY}' one")
        try:
            return cls(**data)
        except TypeError as err:
            raise ConfigurationError(f"{path}: {err}") from err


def monitor_digest(path: str | Path) -> str:
    from fabrivla_rl.data.atomic import directory_digest

    if not Path(path, "monitor.json").exists():
        raise DataError(
            f"no context-shift monitor in {path}: 'fabrivla-rl jcac-study' writes one into <out>/context_shift"
        )
    return directory_digest(Path(path))[:16]


def run_d1t_deployment(plan: D1TDeploymentPlan, *, progress: bool = True, say=print) -> dict:
    """Declare (or check) the study, run every layout's trials (resumable), write the report."""
    from fabrivla_rl.collectors import build_plan
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.studies.d1t_deployment import d1t_report

    t0 = time.perf_counter()
    study = lock_and_load(plan, say, suite="d1t")  # the monitor is locked too
    loaded, record = study.policy, study.record
    run_plan_ = build_plan(
        loaded.suite,
        plan.tasks,
        plan.episodes,
        splits=(plan.split,),
        conditions=plan.conditions,
        first_episode=plan.first_episode,
    )
    config = plan.collect_config()
    t_run = time.perf_counter()
    run_plan(run_plan_, Path(plan.out) / "run", loaded, config, progress=progress, say=say)
    seconds = {"run": time.perf_counter() - t_run, "total": time.perf_counter() - t0}
    report = d1t_report(plan, record, seconds=seconds)
    say(f"d1t deployment study done in {seconds['total']:.0f} s; report in {plan.out}/d1t_report.md")
    return report
