"""JCAC at the paper's scale (Table 2): the frozen head design, calibration and test, and the ``calibrate`` command.

Its plan, its run and its report are modules of this package; the names below load on first use.
"""

from fabrivla_rl._lazy import lazy_getattr

_WHERE = {
    "design_heads": "fabrivla_rl.studies.jcac.run",
    "run_study": "fabrivla_rl.studies.jcac.run",
    "DESIGN_FILE": "fabrivla_rl.studies.jcac.run",
    "PER_TASK": "fabrivla_rl.studies.jcac.run",
    "calibrate_policy": "fabrivla_rl.studies.jcac.calibrate",
    "run_calibration_study": "fabrivla_rl.studies.jcac.report",
    "select_design": "fabrivla_rl.studies.jcac.head_selection",
}
__all__ = sorted(_WHERE)
__getattr__ = lazy_getattr(__name__, _WHERE)
