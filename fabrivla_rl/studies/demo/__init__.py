"""The main job end to end at small scale (``fabrivla-rl demo``): demonstrations to a review page.

Its plan, its run and its report are modules of this package; the names below load on first use.
"""

from fabrivla_rl._lazy import lazy_getattr

_WHERE = {
    "DemoRequest": "fabrivla_rl.studies.demo.plan",
    "DEFAULT_PERTURBATION": "fabrivla_rl.studies.demo.plan",
    "DEFAULT_TASKS": "fabrivla_rl.studies.demo.plan",
    "DEFAULT_MAX_STEPS": "fabrivla_rl.studies.demo.plan",
    "DEMO_GRID": "fabrivla_rl.studies.demo.plan",
    "run_demo": "fabrivla_rl.studies.demo.run",
    "clear": "fabrivla_rl.studies.demo.run",
    "Stages": "fabrivla_rl.studies.demo.run",
    "demo_report": "fabrivla_rl.studies.demo.report",
}
__all__ = sorted(_WHERE)
__getattr__ = lazy_getattr(__name__, _WHERE)
