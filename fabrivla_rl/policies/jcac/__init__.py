"""JCAC: joint split-conformal calibration over the executed action prefix (§4).

The calibration core does not depend on FabriVLA: it needs, per decision, an executed
prefix, a reference prefix and a positive scale σ of the same shape.
"""

from fabrivla_rl.policies.jcac.conformal import (
    Calibration,
    calibrate,
    conformal_rank,
    conformal_quantile,
    in_joint_box,
    joint_scores,
)
from fabrivla_rl.policies.jcac.fit import Decisions, fit_scale_head, load_head, save_head
from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig, make_head
from fabrivla_rl.policies.jcac.module import JCACModule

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
