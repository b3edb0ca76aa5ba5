"""Simulator cloning: run the scripted expert ahead from the state the policy is at, then come back.

In closed loop there is no reference action at the states the policy itself visits. In
simulation one can be made: at a decision, snapshot the simulator *and* every transform of
the decision env (an action-delay buffer, a noise generator, a displacement schedule),
let the suite's scripted expert act for H_e control steps through the same control-step
transforms, record what it commanded (clipped to the action box) as the reference prefix
A*, and restore everything. The policy's episode then goes on as if nothing had happened:
its actions, states, frames and outcome are identical bit for bit
(``tests/envs/test_cloning.py``).

Protocol: the base env and every transform in the stack implement
``snapshot_state() -> object`` and ``restore_state(state)`` (stateless transforms return
``None`` and restore nothing); a stack with a transform that does not is refused with a
clear error rather than cloned wrongly.

A displacement scheduled inside the look-ahead happens there, exactly as it would if the
episode were handed over to the expert at that decision (the restore then undoes it, and
it happens again, on schedule, in the policy's own episode).
"""

from __future__ import annotations

import copy
from contextlib import contextmanager

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import Compose, EnvBase, TransformedEnv

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError

_DATA_ARRAYS: list[str] = []


def _data_arrays(data) -> list[str]:
    """The names of MjData's array fields (state and derived quantities), found once."""
    if not _DATA_ARRAYS:
        _DATA_ARRAYS.extend(n for n in dir(data) if not n.startswith("_") and isinstance(getattr(data, n), np.ndarray))
    return _DATA_ARRAYS


def snapshot_mjdata(data):
    """A copy of a ``mujoco.MjData``: state, derived quantities and the solver's warm start."""
    return copy.copy(data)


def restore_mjdata(data, saved) -> None:
    """Copy ``saved`` (:func:`snapshot_mjdata`) back into ``data`` in place (bit for bit).

    The constraint arrays resize with the contacts; they are outputs of the next step, which
    recomputes them, so arrays whose shape changed are left as they are.
    """
    for name in _data_arrays(data):
        target, value = getattr(data, name), getattr(saved, name)
        if target.shape == value.shape:
            target[...] = value
    data.time = saved.time


_NO_RENDER = torch.tensor(False)


class Stateless:
    """Mixin of a transform with nothing to snapshot (it reads only its inputs)."""

    def snapshot_state(self):
        return None

    def restore_state(self, state) -> None:
        return None


def _parts(env: EnvBase) -> tuple[EnvBase, list]:
    """The base env and every transform around it, innermost first."""
    transforms = []
    while isinstance(env, TransformedEnv):
        t = env.transform
        transforms[:0] = list(t.transforms) if isinstance(t, Compose) else [t]
        env = env.base_env
    return env, transforms


def _cloneable_parts(env: EnvBase) -> list:
    """The base env and its transforms, each checked to implement the snapshot protocol."""
    base, transforms = _parts(env)
    parts = [base, *transforms]
    for part in parts:
        if not (callable(getattr(part, "snapshot_state", None)) and callable(getattr(part, "restore_state", None))):
            raise ConfigurationError(
                f"{type(part).__name__} cannot be cloned: it implements no snapshot_state/restore_state, so a "
                "look-ahead could leave it changed (see fabrivla_rl.envs.cloning)"
            )
    return parts


@contextmanager
def cloned(env: EnvBase):
    """Snapshot ``env`` (base env + transforms) on entry and restore it on exit, even after an error.

    Examples:
        >>> with cloned(decision_env):
        ...     decision_env.step(td)      # anything: a look-ahead
        >>> # decision_env is back where it was, bit for bit
    """
    parts = _cloneable_parts(env)
    _join_in_flight(parts)  # work in flight on the simulator (a deferred tail) finishes before any snapshot
    states = [p.snapshot_state() for p in parts]
    try:
        yield env
    finally:
        _join_in_flight(parts)  # and a tail the look-ahead started, before the restore
        for part, state in zip(parts, states):
            part.restore_state(state)


def _join_in_flight(parts) -> None:
    for part in parts:
        join = getattr(part, "join_deferred", None)
        if callable(join):
            join()


def _executor(env: EnvBase):
    from fabrivla_rl.envs.executor import ChunkExecutor

    for t in _parts(env)[1]:
        if isinstance(t, ChunkExecutor):
            return t
    raise ConfigurationError("expert look-ahead runs inside a decision env (one with a ChunkExecutor)")


def expert_lookahead(env: EnvBase, expert, observation: TensorDictBase, steps: int) -> torch.Tensor:
    """The expert's commanded prefix over the next ``steps`` control steps from where ``env`` is.

    ``observation``: the decision's observation; ``expert``: the suite's scripted expert
    (``act(privileged_observation) -> action``, as :meth:`Suite.make_expert` returns it).
    The steps run through ``env``'s control-step transforms, without rendering; the caller
    restores the state (:func:`cloned`). Rows after a step that ends the episode are NaN.
    Returns ``(steps, d)`` float32: the expert's raw actions clipped to the action box, in
    the same units as the policy's commanded prefix.
    """
    executor = _executor(env)
    spec = executor._beneath()[0].full_action_spec[keys.ACTION_KEY]
    low, high = spec.space.low, spec.space.high
    reference = torch.full((steps, spec.shape[-1]), float("nan"))
    td = observation
    for h in range(steps):
        action = torch.as_tensor(np.asarray(expert.act(td.get(keys.PRIVILEGED_OBS_KEY).numpy())), dtype=torch.float32)
        reference[h] = torch.clamp(action, low.to(action), high.to(action))
        td = executor._control_step(TensorDict({keys.ACTION_KEY: action, keys.RENDER_REQUEST_KEY: _NO_RENDER}))
        if td.get("done").item():
            break
    return reference


def reference_selected(noise_seed: int, decision: int, fraction: float) -> bool:
    """Whether decision ``decision`` of the episode with ``noise_seed`` gets a reference (a seeded subset)."""
    if fraction >= 1:
        return True
    if fraction <= 0:
        return False
    return bool(np.random.default_rng([int(noise_seed) & 0xFFFFFFFF, int(decision), 0x5EF]).random() < fraction)


def drawn_decision(seed: int, task_index: int, window: int) -> int:
    """The one decision D ~ U{0, ..., window - 1} at which an on-policy calibration episode is scored.

    Drawn from the episode's layout ``seed`` and task only, so it does not depend on what the
    policy does: a calibration and a test episode are exchangeable, and the decision is scored
    only if the episode is still running there (successful episodes end early). The same
    layout gets the same D under every condition (common random numbers).
    """
    if window < 1:
        raise ConfigurationError(f"the decision window must be >= 1, got {window}")
    return int(np.random.default_rng([int(seed) & 0xFFFFFFFF, int(task_index), 0xD4A]).integers(window))


__all__ = ["Stateless", "cloned", "drawn_decision", "expert_lookahead", "reference_selected"]
