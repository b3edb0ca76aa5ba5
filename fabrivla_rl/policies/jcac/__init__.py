"""JCAC: joint split-conformal calibration over the executed action prefix (§4).

The calibration core does not depend on FabriVLA: it needs, per decision, an executed
prefix, a reference prefix and a positive scale σ of the same shape.
"""

from fabrivla_rl._lazy import lazy_getattr

_LAZY = {
    **{
        name: "fabrivla_rl.policies.jcac.conformal"
        for name in ("Calibration", "calibrate", "conformal_rank", "conformal_quantile", "in_joint_box", "joint_scores")
    },
    **{name: "fabrivla_rl.policies.jcac.fit" for name in ("Decisions", "fit_scale_head", "load_head", "save_head")},
    "ScaleHeadConfig": "fabrivla_rl.policies.jcac.heads",
    "make_head": "fabrivla_rl.policies.jcac.heads",
    "JCACModule": "fabrivla_rl.policies.jcac.module",  # imports tensordict
}

__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = [
    "Calibration",
    "Decisions",
    "JCACModule",
    "ScaleHeadConfig",
    "calibrate",
    "conformal_quantile",
    "conformal_rank",
    "fit_scale_head",
    "in_joint_box",
    "joint_scores",
    "load_head",
    "make_head",
    "save_head",
]
