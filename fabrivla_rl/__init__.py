"""fabrivla-rl: TorchRL environments and collectors for VLA policies with calibrated action uncertainty.

Importing the package selects MuJoCo's OpenGL backend (see :mod:`fabrivla_rl._gl`) and lets
OpenMP threads wait passively (:mod:`fabrivla_rl.threads`), so import it before ``torch``,
``torchrl`` or ``mujoco``.
"""

from fabrivla_rl import _gl  # noqa: F401  (must run before mujoco is imported)
from fabrivla_rl.threads import passive_waits

passive_waits()  # before torch starts OpenMP (fabrivla_rl.threads says why)

__version__ = "0.1.0"
