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

__all__ = ["Calibration", "calibrate", "conformal_quantile", "conformal_rank", "in_joint_box", "joint_scores"]
