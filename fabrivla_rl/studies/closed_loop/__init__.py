"""The closed-loop coverage study: JCAC at the policy's own states, online conformal, replanning.

Its plan, its run and its report are modules of this package; the names below load on first use.
"""

from fabrivla_rl._lazy import lazy_getattr

_WHERE = {
    "ClosedLoopPlan": "fabrivla_rl.studies.closed_loop.plan",
    "rule_name": "fabrivla_rl.studies.closed_loop.plan",
    "FIXED": "fabrivla_rl.studies.closed_loop.plan",
    "run_closed_loop": "fabrivla_rl.studies.closed_loop.run",
    "freeze_thresholds": "fabrivla_rl.studies.closed_loop.run",
    "calibration_scores": "fabrivla_rl.studies.closed_loop.run",
    "THRESHOLDS_FILE": "fabrivla_rl.studies.closed_loop.run",
    "SCORES_FILE": "fabrivla_rl.studies.closed_loop.run",
    "closed_loop_report": "fabrivla_rl.studies.closed_loop.report",
}
__all__ = sorted(_WHERE)
__getattr__ = lazy_getattr(__name__, _WHERE)
