"""The LIBERO-safety study (§5.3): task-failure ranking, selective risk, event-aligned ranking.

Its plan, its run and its report are modules of this package; the names below load on first use.
"""

from fabrivla_rl._lazy import lazy_getattr

_WHERE = {
    "LiberoSafetyPlan": "fabrivla_rl.studies.libero_safety.plan",
    "run_libero_safety": "fabrivla_rl.studies.libero_safety.run",
    "freeze_window": "fabrivla_rl.studies.libero_safety.run",
    "WINDOW_FILE": "fabrivla_rl.studies.libero_safety.run",
    "libero_safety_report": "fabrivla_rl.studies.libero_safety.report",
    "event_study": "fabrivla_rl.studies.libero_safety.report",
    "load_rollouts": "fabrivla_rl.studies.libero_safety.report",
}
__all__ = sorted(_WHERE)
__getattr__ = lazy_getattr(__name__, _WHERE)
