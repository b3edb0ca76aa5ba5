"""Pick MuJoCo's OpenGL backend before anything imports mujoco (torchrl does, at import).

Defaults to software rendering (OSMesa), which works on CPU-only machines; export
``MUJOCO_GL`` (e.g. ``egl``) before starting Python to choose another backend.
"""

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")
if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
