"""fabrivla-rl: TorchRL environments and collectors for VLA policies with calibrated action uncertainty.

Importing the package selects MuJoCo's OpenGL backend (see :mod:`fabrivla_rl._gl`), so
import it before ``torchrl`` or ``mujoco``.
"""

from fabrivla_rl import _gl  # noqa: F401  (must run before mujoco is imported)

__version__ = "0.1.0"
