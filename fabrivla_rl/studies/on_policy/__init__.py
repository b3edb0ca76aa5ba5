"""The on-policy JCAC study: calibration at the policy's own states against the expert-state set.

Its plan, its run and its report are modules of this package; the names below load on first use.
"""

from fabrivla_rl._lazy import lazy_getattr

_WHERE = {
    "OnPolicyPlan": "fabrivla_rl.studies.on_policy.plan",
    "run_on_policy": "fabrivla_rl.studies.on_policy.run",
    "on_policy_report": "fabrivla_rl.studies.on_policy.report",
}
__all__ = sorted(_WHERE)
__getattr__ = lazy_getattr(__name__, _WHERE)
