"""Keep the caller's OpenGL context current around our rendering.

MuJoCo renders into whichever GL context is current in the thread. Renderers that make
their context current once (gymnasium's, hence Meta-World's ``render()``; robosuite's)
would otherwise draw into ours after one of this package's envs has rendered, and a
render context freed while another is current deletes *that* context's textures and
framebuffers (GL object names are per context). So every render, construction and free
here runs with its own context current and puts the previous one back.
"""

from __future__ import annotations

import contextlib
import ctypes
import os


def current_gl():
    """A handle of the GL context current in this thread (``None``: none, or a backend we cannot read)."""
    backend = os.environ.get("MUJOCO_GL", "").lower()
    try:
        if backend == "osmesa":
            from OpenGL import osmesa

            ctx = osmesa.OSMesaGetCurrentContext()
            if not ctx:
                return None
            width, height, _, buffer = osmesa.OSMesaGetColorBuffer(ctx)
            return ("osmesa", ctx, buffer, width, height)
        if backend == "egl":
            from OpenGL import EGL

            ctx = EGL.eglGetCurrentContext()
            if not ctx:
                return None
            display = EGL.eglGetCurrentDisplay()
            return ("egl", ctx, display, EGL.eglGetCurrentSurface(EGL.EGL_DRAW), EGL.eglGetCurrentSurface(EGL.EGL_READ))
        if backend == "glfw":
            import glfw

            ctx = glfw.get_current_context()
            return ("glfw", ctx) if ctx else None
    except Exception:  # a backend without these entry points (or interpreter shutdown): nothing to restore
        return None
    return None


def make_current(handle) -> None:
    """Make ``handle`` (from :func:`current_gl`) current again; ``None`` changes nothing."""
    if handle is None:
        return
    try:
        if handle[0] == "osmesa":
            from OpenGL import GL, osmesa

            # MuJoCo's (and gymnasium's, robosuite's) OSMesa buffers are float RGBA
            osmesa.OSMesaMakeCurrent(handle[1], handle[2], GL.GL_FLOAT, handle[3], handle[4])
        elif handle[0] == "egl":
            from OpenGL import EGL

            _, ctx, display, draw, read = handle
            EGL.eglMakeCurrent(display, draw, read, ctx)
        elif handle[0] == "glfw":
            import glfw

            glfw.make_context_current(handle[1])
    except Exception:  # restoring is best effort: never fail a render over it
        pass


def is_context_of(handle, gl) -> bool:
    """Whether ``handle`` (from :func:`current_gl`) is the context of MuJoCo's ``GLContext`` ``gl``."""
    if handle is None:
        return False
    ours = getattr(gl, "_context", None)
    try:
        return ctypes.cast(handle[1], ctypes.c_void_p).value == ctypes.cast(ours, ctypes.c_void_p).value
    except Exception:
        return handle[1] is ours


@contextlib.contextmanager
def kept_gl_context():
    """Whatever this block makes current, the context current before it is current after it."""
    previous = current_gl()
    try:
        yield
    finally:
        make_current(previous)


@contextlib.contextmanager
def own_gl_context(gl):
    """Make MuJoCo's ``GLContext`` ``gl`` current for the block, then restore the caller's."""
    with kept_gl_context():
        gl.make_current()
        yield


def free_in_own_context(gl, mjr_context) -> None:
    """Free ``mjr_context`` with its own ``gl`` current, then ``gl``; the caller's context stays current."""
    previous = current_gl()
    was_ours = is_context_of(previous, gl)  # before the free forgets which context it was
    gl.make_current()
    mjr_context.free()
    gl.free()  # releases it where it is current
    if not was_ours:
        make_current(previous)
