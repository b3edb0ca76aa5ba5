"""The D1-T deployment study (§5.5, Table 4): a context-shift score on a frozen policy, clean vs obstacle.

One frozen policy + JCAC artifact + context-shift monitor (fit on the scale-fit split's
contexts, thresholded at the calibration split's finite-sample conformal quantile: what
``fabrivla-rl jcac-study`` writes to ``<jcac dir>/context_shift``), run on the ``d1t`` suite:
``episodes`` trials of the clean layout and as many of the obstacle layout, both under the
night lighting the policy never saw, plus reference trials (default: the clean layout in
daylight, the training scene) that show how far the lighting alone moves the score. The
diagnostic is logging only: nothing changes an executed action.

The plan (``"study": "d1t"``) is declared and locked like the stress study's
(:func:`fabrivla_rl.studies.declared.declare`); the lock also holds the monitor's digest
(:meth:`D1TDeploymentPlan.artifact_fingerprints`).
The trials go into one resumable run buffer (``<out>/run``); the report is
:func:`fabrivla_rl.studies.d1t.report.d1t_report`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.studies.declared import DeclaredPlan, monitor_digest


@dataclass(frozen=True)
class D1TDeploymentPlan(DeclaredPlan):
    """A declared D1-T deployment study.

    Examples:
        >>> plan = D1TDeploymentPlan("artifacts/d1t_deployment_v2_rebuilt", "artifacts/d1t_policy_v2/checkpoint",
        ...                          "artifacts/d1t_policy_v2/jcac/calibration_transformer.json")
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
    context_monitor: str = "artifacts/d1t_policy_v2/jcac/context_shift"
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

    LOCATIONS: ClassVar[tuple[str, ...]] = (*DeclaredPlan.LOCATIONS, "context_monitor")  # locked by digest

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
        from fabrivla_rl.studies.declared import read_plan_file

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
