"""A declared on-policy JCAC study (``fabrivla-rl study on-policy-jcac --plan PLAN``).

For one frozen policy and its expert-state JCAC set, per condition: on-policy calibration
episodes and held-out test episodes (each stops at its drawn decision D ~ U{0..K-1}; the
population is "the decision at D, given the episode is running there",
:mod:`fabrivla_rl.policies.jcac.on_policy`), and ranking episodes that run to their end with
an expert reference at every decision (coverage over all decisions, failure ranking). The
three sets of episodes use disjoint layouts of the plan's split:
``[first_episode, +episodes)`` (ranking), ``[calibration_first_episode, +calibration_episodes)``
and ``[test_first_episode, +test_episodes)``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.studies.declared import DeclaredPlan

PARTS = ("calibration", "test", "ranking")


def condition_dir(condition: str) -> str:
    """A directory name for a condition (``displace@15:0.05:0.0`` -> ``displace_15_0.05_0.0``)."""
    return re.sub(r"[^A-Za-z0-9.]+", "_", condition).strip("_")


def run_path(plan: OnPolicyPlan, condition: str, part: str) -> Path:
    """Where a condition's calibration, test or ranking run buffer is."""
    return Path(plan.out) / "runs" / condition_dir(condition) / part


def artifact_path(plan: OnPolicyPlan, condition: str) -> Path:
    """Where a condition's on-policy JCAC artifact is."""
    return Path(plan.out) / f"calibration_on_policy_{condition_dir(condition)}.json"


@dataclass(frozen=True)
class OnPolicyPlan(DeclaredPlan):
    """A declared on-policy JCAC study (a :class:`~fabrivla_rl.studies.declared.DeclaredPlan` plus its splits).

    ``episodes`` (per task and condition) are the ranking episodes; ``sizes`` may give a
    condition other calibration / test / ranking sizes (``{"brightness@0.6": {"test": 15}}``).

    Examples:
        >>> plan = OnPolicyPlan("runs/op", "artifact:reference_policy_v3/checkpoint", "runs/jcac/calibration_transformer.json",
        ...                     conditions=("nominal", "brightness@0.6"), sizes={"brightness@0.6": {"test": 15}})
        >>> plan.size("brightness@0.6", "test"), plan.size("nominal", "test"), plan.episode_range("test").start
        (15, 30, 3000)
    """

    STUDY: ClassVar[str] = "on-policy-jcac"

    coverage_episodes: int = 0  # the expert-state set's own coverage comes from its JCAC study
    window: int = 20  # K: the drawn decision's range
    calibration_episodes: int = 30  # per task and condition, each stopped at its drawn decision
    test_episodes: int = 30
    calibration_first_episode: int = 2000
    test_first_episode: int = 3000
    sizes: dict = field(default_factory=dict)  # condition -> {part: episodes per task}
    aci_gamma: float = 0.02
    calibration_decisions: str = "runs/jcac_mt10_v3_decisions/calibration"  # the expert-state set's (for ACI)

    # control (added after the first declaration, so outside its plan fingerprint): replanning on the
    # clean ranking episodes' items and seeds, triggered by the on-policy radius (threshold: this
    # quantile of the clean calibration run's decision max radius) or by the context monitor's flag
    # the scale head refit on on-policy decisions (added after the first clean results, so also post hoc):
    # fit_episodes per task of clean episodes that run the window out with a reference at every decision
    fit_episodes: int = 0
    fit_first_episode: int = 4000
    replan_quantile: float | None = None
    replan_monitor: str | None = None
    replan_steps: int = 1
    replan_episodes: int | None = None  # per task: the first of the clean ranking episodes (None: all of them)

    LOCATIONS: ClassVar[tuple[str, ...]] = (*DeclaredPlan.LOCATIONS, "calibration_decisions")
    POST_HOC: ClassVar[tuple[str, ...]] = (
        "replan_quantile",
        "replan_monitor",
        "replan_steps",
        "replan_episodes",
        "fit_episodes",
        "fit_first_episode",
    )

    def replan_rules(self) -> list[str]:
        """The replanning runs this plan asks for (beside fixed H_e, which is the clean ranking run)."""
        rules = [] if self.replan_quantile is None else [f"replan-radius-q{round(100 * self.replan_quantile):02d}"]
        return rules + ([] if self.replan_monitor is None else ["replan-context"])

    def __post_init__(self):
        super().__post_init__()
        if self.window < 1 or self.calibration_episodes < 1 or self.test_episodes < 1:
            raise ConfigurationError("window, calibration_episodes and test_episodes must be >= 1")
        if not self.aci_gamma > 0:
            raise ConfigurationError(f"aci_gamma must be > 0, got {self.aci_gamma}")
        if self.replan_quantile is not None and not 0 < self.replan_quantile < 1:
            raise ConfigurationError(f"replan_quantile must be in (0, 1), got {self.replan_quantile}")
        if self.replan_rules() and "nominal" not in self.conditions:
            raise ConfigurationError("replanning runs on the clean ranking episodes: the plan needs 'nominal'")
        for condition, sizes in self.sizes.items():
            if condition not in self.conditions:
                raise ConfigurationError(f"sizes names '{condition}', which is not among the plan's conditions")
            unknown = set(sizes) - set(PARTS)
            if unknown or not all(int(n) >= 1 for n in sizes.values()):
                raise ConfigurationError(f"sizes['{condition}'] takes {', '.join(PARTS)} (>= 1 each), got {sizes}")
        ranges = {p: self.episode_range(p, max(self.size(c, p) for c in self.conditions)) for p in PARTS}
        ranges["fit"] = range(self.fit_first_episode, self.fit_first_episode + self.fit_episodes)
        pairs = [(a, b) for i, a in enumerate(ranges) for b in list(ranges)[i + 1 :]]
        for a, b in pairs:
            if set(ranges[a]) & set(ranges[b]):
                raise ConfigurationError(
                    f"the {a} and {b} episodes share layouts ({ranges[a].start}..{ranges[a].stop - 1} and "
                    f"{ranges[b].start}..{ranges[b].stop - 1}): on-policy splits must be disjoint"
                )

    def size(self, condition: str, part: str) -> int:
        """Episodes per task of ``part`` under ``condition``."""
        default = {"calibration": self.calibration_episodes, "test": self.test_episodes, "ranking": self.episodes}
        return int(self.sizes.get(condition, {}).get(part, default[part]))

    def episode_range(self, part: str, episodes: int | None = None) -> range:
        first = {
            "calibration": self.calibration_first_episode,
            "test": self.test_first_episode,
            "ranking": self.first_episode,
        }[part]
        return range(first, first + (self.size("nominal", part) if episodes is None else episodes))
