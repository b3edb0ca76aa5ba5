"""Running a declared D1-T deployment study: every layout's trials, then the report."""

from __future__ import annotations

import time
from pathlib import Path

from fabrivla_rl.studies.d1t.plan import D1TDeploymentPlan
from fabrivla_rl.studies.declared import lock_and_load


def run_d1t_deployment(plan: D1TDeploymentPlan, *, progress: bool = True, say=print) -> dict:
    """Declare (or check) the study, run every layout's trials (resumable), write the report."""
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.studies.d1t.report import d1t_report

    t0 = time.perf_counter()
    study = lock_and_load(plan, say, suite="d1t")  # the monitor is locked too
    loaded, record = study.policy, study.record
    run_plan_ = plan.run_plan(loaded.suite)
    config = plan.collect_config()
    t_run = time.perf_counter()
    run_plan(run_plan_, Path(plan.out) / "run", loaded, config, progress=progress, say=say)
    seconds = {"run": time.perf_counter() - t_run, "total": time.perf_counter() - t0}
    report = d1t_report(plan, record, seconds=seconds)
    say(f"d1t deployment study done in {seconds['total']:.0f} s; report in {plan.out}/d1t_report.md")
    return report
