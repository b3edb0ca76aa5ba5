"""Running a declared on-policy JCAC study: per condition, calibration, test and ranking runs, then q̂.

On disk (every run resumable)::

    <out>/runs/<condition>/{calibration,test,ranking}   run buffers (decision + episode tables)
    <out>/calibration_on_policy_<condition>.json        the on-policy JCAC artifact of the condition
    <out>/calibration_scores.json                       the expert-state set's calibration scores (ACI)
    <out>/runs/timing.json                              wall time of the episodes run, per run
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from fabrivla_rl.studies.on_policy.plan import PARTS, OnPolicyPlan, artifact_path, run_path


def part_config(plan: OnPolicyPlan, part: str):
    """Calibration and test episodes stop at their drawn decision; ranking episodes run out, referenced throughout."""
    if part == "ranking":
        return plan.collect_config(reference_fraction=1.0)
    return plan.collect_config(drawn_window=plan.window, stop_at_drawn=True)


def calibrate_condition(plan: OnPolicyPlan, condition: str, loaded, suite) -> object:
    """The condition's on-policy artifact from its calibration run (written once, then read)."""
    from fabrivla_rl.artifacts import resolve
    from fabrivla_rl.data import RunBuffer
    from fabrivla_rl.policies.jcac.conformal import Calibration
    from fabrivla_rl.policies.jcac.on_policy import calibrate_on_policy, drawn_rows
    from fabrivla_rl.policies.loading import jcac_head_dir

    path = artifact_path(plan, condition)
    expert = Calibration.load(resolve(plan.jcac))
    rows = drawn_rows(RunBuffer(run_path(plan, condition, "calibration")).decisions(), plan.window)
    test = drawn_rows(RunBuffer(run_path(plan, condition, "test")).decisions(), plan.window)
    artifact = calibrate_on_policy(
        rows,
        expert.alpha,
        tasks=suite.tasks,
        condition=condition,
        window=plan.window,
        head=str(jcac_head_dir(str(resolve(plan.jcac)), expert)),
        policy_fingerprint=loaded.fingerprint,
        test_rows=test,
    )
    artifact.save(path)
    return artifact


def run_on_policy(plan: OnPolicyPlan, *, progress: bool = True, say=print) -> dict:
    """Declare (or check) the study, run every condition's three runs (resumable), calibrate, report."""
    from fabrivla_rl.collectors import build_plan
    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.studies.closed_loop.run import calibration_scores
    from fabrivla_rl.studies.declared import lock_and_load
    from fabrivla_rl.studies.on_policy.report import on_policy_report

    t0 = time.perf_counter()
    study = lock_and_load(plan, say)
    expert_scores = calibration_scores(plan, study.frozen.fingerprint)
    loaded, suite = study.policy, get_suite(study.policy.suite)
    timing_path = Path(plan.out) / "runs" / "timing.json"
    timing = json.loads(timing_path.read_text()) if timing_path.exists() else {}
    artifacts = {}
    for condition in plan.conditions:
        for part in PARTS:
            episodes = plan.size(condition, part)
            run = build_plan(
                loaded.suite,
                plan.tasks,
                episodes,
                splits=(plan.split,),
                conditions=(condition,),
                first_episode=plan.episode_range(part).start,
            )
            say(f"{condition} / {part}: {len(run)} episodes")
            summary = run_plan(run, run_path(plan, condition, part), loaded, part_config(plan, part), progress, say)
            if summary["ran"]:
                entry = timing.setdefault(f"{condition}/{part}", {"seconds": 0.0, "episodes": 0})
                entry["seconds"] += summary["seconds"]
                entry["episodes"] += summary["ran"]
                timing_path.parent.mkdir(parents=True, exist_ok=True)
                timing_path.write_text(json.dumps(timing, indent=2))
        artifacts[condition] = calibrate_condition(plan, condition, study.frozen, suite)
        say(f"{condition}: on-policy q̂ = {artifacts[condition].q_hat:.3f} from {artifacts[condition].n} decisions")
    report = on_policy_report(
        plan, study.fingerprints, artifacts, expert_scores, timing, seconds=time.perf_counter() - t0
    )
    say(f"on-policy JCAC study done in {time.perf_counter() - t0:.0f} s; report in {plan.out}/on_policy_report.md")
    return report
