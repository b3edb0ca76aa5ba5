"""The component ablation (§5.4): the full model against each variant without one component.

Its plan, its run and its report are modules of this package; the names below load on first use.
"""

from fabrivla_rl._lazy import lazy_getattr

_WHERE = {
    "AblationPlan": "fabrivla_rl.studies.ablation.plan",
    "VARIANTS": "fabrivla_rl.studies.ablation.plan",
    "run_ablation": "fabrivla_rl.studies.ablation.run",
    "ablation_report": "fabrivla_rl.studies.ablation.report",
}
__all__ = sorted(_WHERE)
__getattr__ = lazy_getattr(__name__, _WHERE)
