"""The D1-T deployment study (§5.5, Table 4): a context-shift score on a frozen policy, clean vs obstacle.

Its plan, its run and its report are modules of this package; the names below load on first use.
"""

from fabrivla_rl._lazy import lazy_getattr

_WHERE = {
    "D1TDeploymentPlan": "fabrivla_rl.studies.d1t.plan",
    "monitor_digest": "fabrivla_rl.studies.declared",
    "run_d1t_deployment": "fabrivla_rl.studies.d1t.run",
    "d1t_report": "fabrivla_rl.studies.d1t.report",
    "trial_table": "fabrivla_rl.studies.d1t.report",
}
__all__ = sorted(_WHERE)
__getattr__ = lazy_getattr(__name__, _WHERE)
