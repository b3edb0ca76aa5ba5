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

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.pipelines.declared import lock_and_load
from fabrivla_rl.pipelines.stress import StressPlan

THRESHOLDS_FILE = "thresholds.json"
SCORES_FILE = "calibration_scores.json"
FIXED = "fixed-h5"


def rule_name(quantile: float | None) -> str:
    return FIXED if quantile is None else f"replan-q{round(100 * quantile):02d}"


@dataclass(frozen=True)
class ClosedLoopPlan(StressPlan):
    """A declared closed-loop coverage study (a :class:`StressPlan` plus what this study adds).

    Examples:
        >>> plan = ClosedLoopPlan("docs/closed_loop_mt10", "docs/reference_policy/checkpoint",
        ...                       "docs/jcac_mt10/calibration_transformer.json", episodes=3,
        ...                       conditions=("nominal", "delay@1"), curve_quantiles=(0.5,))
        >>> [name for name, _, _ in plan.rules()]
        ['fixed-h5', 'replan-q75', 'replan-q50']
    """

    STUDY: ClassVar[str] = "closed-loop-coverage"

    coverage_episodes: int = 0  # expert-state coverage comes from the reports named below
    calibration_decisions: str = "runs/jcac_mt10_decisions/calibration"  # the artifact's calibration split
    calibration_report: str | None = "docs/jcac_mt10/calibration_report.json"  # clean expert-state coverage
    stress_report: str | None = "docs/stress_mt10/stress_report.json"  # expert-state coverage per static condition
    context_monitor: str | None = "docs/jcac_mt10/context_shift"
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

    #: Added after the first declaration (docs/closed_loop_mt10), so outside its plan fingerprint.
    POST_HOC: ClassVar[tuple[str, ...]] = ("tracking_lr",)

    def rules(self) -> list[tuple[str, float | None, tuple[str, ...]]]:
        """``(name, quantile, conditions)`` of every run: fixed H_e, the frozen threshold, the curve."""
        return [
            (FIXED, None, self.conditions),
            (rule_name(self.replan_quantile), self.replan_quantile, self.conditions),
            *[(rule_name(q), q, self.curve_conditions) for q in self.curve_quantiles],
        ]


def freeze_thresholds(plan: ClosedLoopPlan, loaded, *, progress: bool = True, say=print) -> dict:
    """Run the clean development run and freeze the radius thresholds (once; later runs read them)."""
    from fabrivla_rl.collectors import build_plan
    from fabrivla_rl.data import RunBuffer
    from fabrivla_rl.pipelines.collection import run_plan

    out = Path(plan.out)
    path = out / THRESHOLDS_FILE
    quantiles = sorted({plan.replan_quantile, *plan.curve_quantiles})
    dev = {
        "split": plan.split,
        "first_episode": plan.dev_first_episode,
        "episodes": plan.dev_episodes,
        "tasks": plan.tasks,
        "condition": "nominal",
        "rule": FIXED,
    }
    if path.exists():
        frozen = json.loads(path.read_text())
        if frozen["dev"] != dev or sorted(float(q) for q in frozen["thresholds"]) != quantiles:
            raise DataError(f"{path} was frozen for another development run or quantiles; declare a new study")
        return {float(q): v for q, v in frozen["thresholds"].items()}
    dev_plan = build_plan(
        loaded.suite, plan.tasks, plan.dev_episodes, splits=(plan.split,), first_episode=plan.dev_first_episode
    )
    run_plan(dev_plan, out / "dev", loaded, plan.collect_config(), progress=progress, say=say)
    radii = RunBuffer(out / "dev").decisions()["max_radius"].double().numpy()
    thresholds = {q: float(np.quantile(radii, q)) for q in quantiles}
    path.write_text(
        json.dumps(
            {"dev": dev, "decisions": int(len(radii)), "thresholds": {str(q): t for q, t in thresholds.items()}},
            indent=2,
        )
    )
    say(
        f"froze replanning thresholds on {len(radii)} development decisions: "
        + ", ".join(f"q{q:g} = {t:.3f}" for q, t in thresholds.items())
    )
    return thresholds


def calibration_scores(plan: ClosedLoopPlan, fingerprint: str) -> np.ndarray:
    """The calibration split's joint scores under the frozen head (cached in ``<out>``); q̂ is checked."""
    import torch

    from fabrivla_rl.policies.jcac.conformal import conformal_quantile, joint_scores
    from fabrivla_rl.policies.jcac.decisions import load_decisions
    from fabrivla_rl.policies.loading import load_jcac

    head, calibration, _ = load_jcac(plan.jcac, fingerprint)
    path = Path(plan.out) / SCORES_FILE
    if path.exists():
        scores = np.asarray(json.loads(path.read_text())["scores"])
    else:
        if not Path(plan.calibration_decisions).exists():
            raise DataError(
                f"the calibration decisions {plan.calibration_decisions} do not exist: rebuild them with "
                "the JCAC study's commands (README, 'JCAC at the paper's scale')"
            )
        table, _ = load_decisions(plan.calibration_decisions)
        with torch.no_grad():
            sigma = head(table["prefix"], table["context"], table["state"])
        scores = joint_scores(table["reference"], table["prefix"], sigma).double().numpy()
    q_hat = conformal_quantile(scores, calibration.alpha)
    if len(scores) != calibration.n or abs(q_hat - calibration.q_hat) > 1e-5 * max(1.0, abs(calibration.q_hat)):
        raise DataError(
            f"the calibration scores ({len(scores)}, q̂ {q_hat:.6f}) are not the ones {plan.jcac} was "
            f"calibrated on ({calibration.n}, q̂ {calibration.q_hat:.6f})"
        )
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(
            json.dumps(
                {"jcac": plan.jcac, "n": len(scores), "q_hat": calibration.q_hat, "scores": [float(s) for s in scores]}
            )
        )
    return scores


def run_closed_loop(plan: ClosedLoopPlan, *, progress: bool = True, say=print) -> dict:
    """Declare (or check) the study, freeze the thresholds, run every rule (resumable), write the report."""
    from fabrivla_rl.collectors import build_plan
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.studies.closed_loop import closed_loop_report

    t0 = time.perf_counter()
    study = lock_and_load(plan, say)
    scores = calibration_scores(plan, study.frozen.fingerprint)
    loaded, lock = study.policy, study.fingerprints
    thresholds = freeze_thresholds(plan, loaded, progress=progress, say=say)
    timing_path = Path(plan.out) / "runs" / "timing.json"
    timing = json.loads(timing_path.read_text()) if timing_path.exists() else {}
    for name, quantile, conditions in plan.rules():
        run = build_plan(
            loaded.suite,
            plan.tasks,
            plan.episodes,
            splits=(plan.split,),
            conditions=conditions,
            first_episode=plan.first_episode,
        )
        config = plan.collect_config(
            reference_fraction=plan.reference_fraction,
            replan_steps=plan.replan_steps,
            replan_threshold=None if quantile is None else thresholds[quantile],
        )
        say(f"{name}: " + ("fixed H_e" if quantile is None else f"replan when max radius > {thresholds[quantile]:.3f}"))
        summary = run_plan(run, Path(plan.out) / "runs" / name, loaded, config, progress=progress, say=say)
        if summary["ran"]:  # wall time of the episodes run now (a resumed run adds to it)
            entry = timing.setdefault(name, {"seconds": 0.0, "episodes": 0})
            entry["seconds"] += summary["seconds"]
            entry["episodes"] += summary["ran"]
            timing_path.write_text(json.dumps(timing, indent=2))
    report = closed_loop_report(plan, lock, thresholds, scores, timing, seconds=time.perf_counter() - t0)
    say(
        f"closed-loop coverage study done in {time.perf_counter() - t0:.0f} s; report in "
        f"{plan.out}/closed_loop_report.md"
    )
    return report
