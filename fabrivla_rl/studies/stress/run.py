"""Running a declared stress study (§5.3): every condition's closed loop, expert-state coverage, the report."""

from __future__ import annotations

from pathlib import Path

from fabrivla_rl.studies.declared import lock_and_load
from fabrivla_rl.studies.stress.plan import StressPlan


def run_stress(plan: StressPlan, *, progress: bool = True, say=print) -> dict:
    """Declare (or check) the study, collect every condition (resumable), write the report."""
    import time

    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.studies.stress.coverage import coverage_under_conditions
    from fabrivla_rl.studies.stress.report import stress_report

    t0 = time.perf_counter()
    study = lock_and_load(plan, say)
    loaded = study.policy
    run_plan_ = plan.run_plan(loaded.suite)
    config = plan.collect_config()
    run_plan(run_plan_, Path(plan.out) / "run", loaded, config, progress=progress, say=say)
    coverage = coverage_under_conditions(plan, study.frozen, progress=progress, say=say)
    report = stress_report(plan, study.fingerprints, coverage, seconds=time.perf_counter() - t0)
    say(f"stress study done in {time.perf_counter() - t0:.0f} s; report in {plan.out}/stress_report.md")
    return report
