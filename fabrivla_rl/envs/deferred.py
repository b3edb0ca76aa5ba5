"""The deferred tail of a prefix: execution with a latency budget of ``d`` control steps.

With latency ``d > 0`` the chunk executor runs a prefix in two parts. A decision's step
runs the first ``H_e - d`` actions (the *head*), renders the observation the next query
reads, and returns; the last ``d`` actions (the *tail*) run while that query is computed,
and the next step first finishes them. So the next decision is computed from the
observation rendered ``d`` steps before the prefix ends, and its chunk is executed from
index ``d`` (:class:`~fabrivla_rl.policies.latency.LatencyOffset`, policy side).

:class:`DeferredTail` runs the tail either at the next step (``concurrent=False``) or in a
background thread started when the step returns (``concurrent=True``); the next step joins
it. The simulator sees the same calls in the same order either way, so the two modes
differ in wall time only. MuJoCo releases the GIL inside ``mj_step``, and torch inside its
ops, so the thread overlaps with the policy query of the collecting process.

While a thread runs, it alone may touch the simulator: whatever reads or writes the base
env between a step's return and the next step (a reset, a snapshot, a close) joins the
thread first (the executor does at a reset; :func:`fabrivla_rl.envs.cloning.cloned` before a
snapshot; :func:`join_deferred` before a close).
"""

from __future__ import annotations

import threading

import numpy as np
import torch

from fabrivla_rl.errors import EnvError

Outcome = tuple[list[torch.Tensor], bool, bool]  # executed actions, done, success


def run_actions(env, rows: np.ndarray) -> Outcome:
    """Apply ``rows`` through ``env.control_step`` until the episode ends (:class:`ControlStepEnv`)."""
    executed, success = [], False
    for row in rows:
        done, ok = env.control_step(row)
        executed.append(torch.from_numpy(env.last_executed_action))
        success |= ok
        if done:
            return executed, True, success
    return executed, False, success


class DeferredTail:
    """The last ``d`` actions of a prefix, run now in a thread (``concurrent``) or later by :meth:`result`.

    ``rows`` must be the tail's own copy: the caller's prefix buffer may be overwritten by
    the next query before the tail runs.

    Examples:
        >>> tail = DeferredTail(base_env, prefix[-2:].numpy().copy(), concurrent=True)
        >>> ...                                     # the policy queries meanwhile
        >>> executed, done, success = tail.result()  # joins; errors re-raised here
    """

    __slots__ = ("env", "rows", "thread", "outcome", "error")

    def __init__(self, env, rows: np.ndarray, concurrent: bool):
        self.env, self.rows = env, rows
        self.outcome: Outcome | None = None
        self.error: BaseException | None = None
        self.thread = None
        if concurrent:
            self.thread = threading.Thread(target=self._run, name="chunk-tail")
            self.thread.start()

    def _run(self) -> None:
        try:
            self.outcome = run_actions(self.env, self.rows)
        except BaseException as err:  # noqa: BLE001  (re-raised at the join, in the caller's thread)
            self.error = err

    @property
    def ran(self) -> bool:
        return self.outcome is not None or self.error is not None

    def join(self) -> DeferredTail:
        """Wait for a running thread (nothing is in flight afterwards); a serial tail stays pending."""
        if self.thread is not None:
            self.thread.join()
            self.thread = None
        return self

    def result(self) -> Outcome:
        """Run (serial) or join (concurrent) the tail; its error, if any, raised here naming the env."""
        self.join()
        try:
            if not self.ran:
                self._run()
            if self.error is not None:
                raise self.error
        except Exception as err:
            task = getattr(self.env, "task", type(self.env).__name__)
            raise EnvError(
                f"{task}: the deferred tail of the previous prefix failed: {type(err).__name__}: {err}"
            ) from err
        return self.outcome

    def snapshot(self) -> DeferredTail:
        """A joined copy (simulator cloning keeps it beside the env's own snapshot)."""
        self.join()
        copy = DeferredTail(self.env, self.rows, concurrent=False)
        copy.outcome, copy.error = self.outcome, self.error
        return copy


def join_deferred(env) -> None:
    """Join every deferred tail in ``env``'s stack: call it before closing or cloning a decision env.

    (``TransformedEnv.close`` closes the base env before its transforms.)
    """
    from torchrl.envs import Compose, TransformedEnv

    while isinstance(env, TransformedEnv):
        transform = env.transform
        for t in transform.transforms if isinstance(transform, Compose) else [transform]:
            join = getattr(t, "join_deferred", None)
            if callable(join):
                join()
        env = env.base_env


__all__ = ["DeferredTail", "join_deferred", "run_actions"]
