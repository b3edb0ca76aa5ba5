"""The stress study (§5.3): a frozen policy + JCAC set in closed loop, clean and perturbed.

Its plan, its run and its report are modules of this package; the names below load on first use.
"""

from fabrivla_rl._lazy import lazy_getattr

_WHERE = {
    "StressPlan": "fabrivla_rl.studies.stress.plan",
    "run_stress": "fabrivla_rl.studies.stress.run",
    "coverage_under_conditions": "fabrivla_rl.studies.stress.coverage",
    "stress_report": "fabrivla_rl.studies.stress.report",
}
__all__ = sorted(_WHERE)
__getattr__ = lazy_getattr(__name__, _WHERE)
