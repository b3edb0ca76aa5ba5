"""Running a declared closed-loop coverage study: the development run, frozen thresholds, one run per rule."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from fabrivla_rl.errors import DataError
from fabrivla_rl.studies.closed_loop.plan import FIXED, ClosedLoopPlan
from fabrivla_rl.studies.declared import lock_and_load

THRESHOLDS_FILE = "thresholds.json"


SCORES_FILE = "calibration_scores.json"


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
    from fabrivla_rl.studies.closed_loop.report import closed_loop_report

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
