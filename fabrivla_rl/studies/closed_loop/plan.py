"""The closed-loop coverage study: JCAC's coverage at the policy's own states, online conformal, replanning.

The paper measures JCAC's coverage at expert states only: in closed loop there is no
reference action where the policy itself goes. Simulator cloning
(:mod:`fabrivla_rl.envs.cloning`) makes one at every decision, so this study measures,
for one frozen policy + JCAC set and a declared plan (``fabrivla-rl study closed-loop-coverage``):

1. on-policy joint coverage of the frozen set, clean and under each perturbation, beside
   the expert-state coverage of the same calibration; by decision index, by the context
   kNN distance from the expert-state distribution, and per task;
2. adaptive conformal inference (:class:`~fabrivla_rl.policies.jcac.online.AdaptiveConformal`)
   on each condition's stream of on-policy scores against the frozen q̂;
3. radius-triggered replanning (:mod:`fabrivla_rl.policies.replanning`) with a threshold
   frozen on a separate clean development run, against fixed-H_e on the same plan and seeds.

Runs on disk (all resumable): ``<out>/dev`` (the development run), ``<out>/thresholds.json``
(frozen before any study run starts), ``<out>/runs/<rule>`` (one run buffer per rule), and
``<out>/calibration_scores.json`` (the calibration split's scores, for ACI; checked
against the artifact's q̂).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.studies.declared import DeclaredPlan, monitor_digest

FIXED = "fixed-h5"


def rule_name(quantile: float | None) -> str:
    return FIXED if quantile is None else f"replan-q{round(100 * quantile):02d}"


@dataclass(frozen=True)
class ClosedLoopPlan(DeclaredPlan):
    """A declared closed-loop coverage study (a :class:`~fabrivla_rl.studies.declared.DeclaredPlan` plus what this study adds).

    Examples:
        >>> plan = ClosedLoopPlan("artifacts/closed_loop_mt10_v3_mw312", "artifact:reference_policy_v3/checkpoint",
        ...                       "artifacts/jcac_mt10_v3_mw312/calibration_transformer.json", episodes=3,
        ...                       conditions=("nominal", "delay@1"), curve_quantiles=(0.5,))
        >>> [name for name, _, _ in plan.rules()]
        ['fixed-h5', 'replan-q75', 'replan-q50']
    """

    STUDY: ClassVar[str] = "closed-loop-coverage"

    coverage_episodes: int = 0  # expert-state coverage comes from the reports named below
    calibration_decisions: str = "runs/jcac_mt10_v3_decisions/calibration"  # the artifact's calibration split
    calibration_report: str | None = (
        "artifacts/jcac_mt10_v3_mw312/calibration_report.json"  # clean expert-state coverage
    )
    stress_report: str | None = (
        "artifacts/stress_mt10_v3_mw312/stress_report.json"  # expert-state coverage per static condition
    )
    context_monitor: str | None = "artifacts/jcac_mt10_v3_mw312/context_shift"
    reference_fraction: float = 1.0
    aci_gamma: float = 0.02
    tracking_lr: float = 0.5  # quantile tracking of the multiplier (score units per step)
    dev_episodes: int = 2  # clean episodes per task of the development run (threshold freezing)
    dev_first_episode: int = 200
    replan_quantile: float = 0.75  # the frozen threshold: this quantile of the dev run's decision max radius
    curve_quantiles: tuple[float, ...] = (0.5, 0.9)  # more thresholds, on curve_conditions only
    curve_conditions: tuple[str, ...] = ("nominal",)
    replan_steps: int = 1

    def __post_init__(self):
        super().__post_init__()
        for name in ("curve_quantiles", "curve_conditions"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        quantiles = (self.replan_quantile, *self.curve_quantiles)
        if not all(0 < q < 1 for q in quantiles) or len(set(quantiles)) < len(quantiles):
            raise ConfigurationError(f"replanning quantiles must be distinct and in (0, 1), got {list(quantiles)}")
        missing = set(self.curve_conditions) - set(self.conditions)
        if missing:
            raise ConfigurationError(f"curve_conditions {sorted(missing)} are not among the plan's conditions")
        main = range(self.first_episode, self.first_episode + self.episodes)
        dev = range(self.dev_first_episode, self.dev_first_episode + self.dev_episodes)
        if self.dev_episodes < 1 or set(main) & set(dev):
            raise ConfigurationError(
                f"the development run needs >= 1 episode per task, disjoint from the study's "
                f"(episodes {main.start}..{main.stop - 1}; dev {dev.start}..{dev.stop - 1})"
            )
        if not 0 < self.reference_fraction <= 1 or not self.aci_gamma > 0 or not self.tracking_lr > 0:
            raise ConfigurationError("reference_fraction must be in (0, 1], aci_gamma and tracking_lr > 0")

    def to_dict(self) -> dict:
        d = super().to_dict()
        d.update(curve_quantiles=list(self.curve_quantiles), curve_conditions=list(self.curve_conditions))
        return d

    #: Added after the first declaration (artifacts/closed_loop_mt10), so outside its plan fingerprint.
    POST_HOC: ClassVar[tuple[str, ...]] = ("tracking_lr",)
    #: Paths outside the plan fingerprint: the monitor is locked by digest, the calibration
    #: decisions are checked against the artifact's q̂ when read, and the two reports are
    #: comparison rows quoted with their source.
    LOCATIONS: ClassVar[tuple[str, ...]] = (
        *DeclaredPlan.LOCATIONS,
        "calibration_decisions",
        "calibration_report",
        "stress_report",
        "context_monitor",
    )

    def artifact_fingerprints(self) -> dict[str, str]:
        return {"context_monitor": monitor_digest(self.context_monitor)} if self.context_monitor else {}

    def rules(self) -> list[tuple[str, float | None, tuple[str, ...]]]:
        """``(name, quantile, conditions)`` of every run: fixed H_e, the frozen threshold, the curve."""
        return [
            (FIXED, None, self.conditions),
            (rule_name(self.replan_quantile), self.replan_quantile, self.conditions),
            *[(rule_name(q), q, self.curve_conditions) for q in self.curve_quantiles],
        ]
