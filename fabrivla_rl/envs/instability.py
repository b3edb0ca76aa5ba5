"""MuJoCo's instability warnings are failures, not silent resets.

When a simulation diverges MuJoCo warns ("Nan, Inf or huge value in QPOS at DOF 9. The
simulation is unstable") and resets the state to the model's default, so an episode would
go on from somewhere else and could even be counted a success; by default the warning also
lands in ``MUJOCO_LOG.TXT`` in the user's working directory. Here a process-wide warning
handler (``mujoco.set_mju_user_warning``, installed with the package's GL set-up) keeps the
warnings instead: :func:`raise_if_unstable` turns a bad-QPOS/QVEL/QACC warning since the last
check into a :class:`SimulationUnstable` error, which ends the episode as failed-to-run with
the warning in its row (the collectors' step, the expert's demonstrations and expert-state
decisions check after every step); other MuJoCo warnings become Python warnings. Nothing is
written to the working directory.

Examples:
    >>> install()
    >>> env.step(td); raise_if_unstable()   # SimulationUnstable("MuJoCo: Nan, Inf or huge value in QPOS ...")
"""

from __future__ import annotations

import re
import warnings

from fabrivla_rl.errors import EnvError

UNSTABLE = re.compile(r"Nan, Inf or huge value in (QPOS|QVEL|QACC)")
_PENDING: list[str] = []
_INSTALLED: list[bool] = [False]


class SimulationUnstable(EnvError):
    """The simulator diverged (MuJoCo reset its state): the episode cannot count."""


def _keep(message: str) -> None:
    _PENDING.append(str(message).strip())


def install() -> None:
    """Route MuJoCo's warnings here (once per process; a no-op without MuJoCo)."""
    if _INSTALLED[0]:
        return
    try:
        import mujoco
    except ImportError:
        return
    mujoco.set_mju_user_warning(_keep)
    _INSTALLED[0] = True


def raise_if_unstable() -> None:
    """Raise :class:`SimulationUnstable` if MuJoCo reported an instability since the last call."""
    if not _PENDING:
        return
    pending, _PENDING[:] = list(_PENDING), []
    unstable = [m for m in pending if UNSTABLE.search(m)]
    for message in pending:
        if message not in unstable:
            warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)
    if unstable:
        raise SimulationUnstable(f"MuJoCo: {unstable[0]} (the simulator reset its state; the episode is void)")


def discard() -> None:
    """Forget pending warnings (a new episode starts from a fresh reset)."""
    _PENDING.clear()
