"""Two pipelines in threads of one process, taking turns of a fixed number of policy calls.

Why: on shared cores the speed drifts by ±15 % over seconds to minutes, more than the
difference a collector benchmark has to resolve. Run one after the other, two pipelines
meet different conditions; in turns a few seconds long they meet the same ones, and each
pair of neighbouring turns gives one ratio. A pipeline that waits for its turn is blocked
at its policy call, so its worker processes are idle too: only one pipeline runs at a time.

Usage: wrap each pipeline's policy with :meth:`Turns.gate`, start both pipelines in
threads, and read :meth:`Turns.paired_ratios` once they have finished.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
from scipy import stats
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


@dataclass(frozen=True)
class Turn:
    name: str
    calls: int
    decisions: int  # real decisions (rows of idle envs excluded)
    batch_rows: int  # rows of the batches, idle ones included
    seconds: float

    @property
    def rate(self) -> float:
        return self.decisions / self.seconds


class Turns:
    """Lets the pipelines ``names`` run alternately, ``calls`` policy calls per turn.

    Turns begin once every pipeline has made its first call (so start-up is not timed)
    and strictly alternate while both run; the pipeline left over runs alone, untimed
    for pairing.
    """

    def __init__(self, names: tuple[str, str], calls: int):
        self.names, self.calls = names, calls
        self._cond = threading.Condition()
        self._ready: set[str] = set()
        self._finished: set[str] = set()
        self._turn: str | None = None
        self._count = self._decisions = self._rows = 0
        self._started = 0.0
        self.turns: list[Turn] = []

    def gate(self, name: str, policy, count_decisions=None) -> GatedPolicy:
        """``policy``, made to wait for ``name``'s turn before each call."""
        return GatedPolicy(policy, self, name, count_decisions)

    def _other(self, name: str) -> str:
        return self.names[1] if name == self.names[0] else self.names[0]

    def _hand_over(self, now: float) -> None:
        if self._turn is not None:
            self.turns.append(Turn(self._turn, self._count, self._decisions, self._rows, now - self._started))
            nxt = self._other(self._turn)
            self._turn = self._turn if nxt in self._finished else nxt
        else:
            self._turn = self.names[0]
        self._count = self._decisions = self._rows = 0
        self._started = now
        self._cond.notify_all()

    def enter(self, name: str, decisions: int, rows: int) -> None:
        with self._cond:
            if name not in self._ready:
                self._ready.add(name)
                if len(self._ready) == len(self.names):
                    self._hand_over(time.perf_counter())
            elif self._turn == name and self._count >= self.calls and self._other(name) not in self._finished:
                self._hand_over(time.perf_counter())
            while self._turn != name and self._other(name) not in self._finished:
                self._cond.wait()
            self._count += 1
            self._decisions += decisions
            self._rows += rows

    def finish(self, name: str) -> None:
        """``name`` made its last call (call it from a ``finally``: a failing pipeline must not block the other)."""
        with self._cond:
            self._finished.add(name)
            if self._turn == name:
                self._hand_over(time.perf_counter())
            self._cond.notify_all()

    def _is_full(self, turn: Turn) -> bool:
        return turn.calls == self.calls and turn.decisions == turn.batch_rows

    def full(self, name: str) -> list[Turn]:
        """``name``'s turns with ``calls`` calls and no idle rows (the last turns of a run have some)."""
        return [t for t in self.turns if t.name == name and self._is_full(t)]

    def paired_ratios(self) -> list[float]:
        """Rate of ``names[0]`` over ``names[1]``, for each turn and the other's next turn (both full)."""
        first, second = self.names
        return [
            a.rate / b.rate
            for a, b in zip(self.turns, self.turns[1:])
            if (a.name, b.name) == (first, second) and self._is_full(a) and self._is_full(b)
        ]


def median_with_ci(values: list[float], confidence: float = 0.95) -> dict:
    """The median and a bootstrap confidence interval for it (SciPy, percentile method)."""
    if len(values) < 3:
        return {
            "median": float(np.median(values)) if values else float("nan"),
            "ci": [float("nan")] * 2,
            "n": len(values),
        }
    res = stats.bootstrap(
        (np.asarray(values),),
        np.median,
        confidence_level=confidence,
        method="percentile",
        n_resamples=5000,
        random_state=0,
    )
    ci = res.confidence_interval
    return {"median": float(np.median(values)), "ci": [float(ci.low), float(ci.high)], "n": len(values)}


class GatedPolicy(TensorDictModuleBase):
    """A policy that waits for its pipeline's turn before each call (see :class:`Turns`)."""

    def __init__(self, policy, turns: Turns, name: str, count_decisions=None):
        super().__init__()
        self.policy, self.turns, self.name = policy, turns, name
        self.count_decisions = count_decisions or (lambda td: td.numel())
        self.in_keys = list(getattr(policy, "in_keys", []))
        self.out_keys = list(getattr(policy, "out_keys", []))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.turns.enter(self.name, self.count_decisions(tensordict), tensordict.numel())
        return self.policy(tensordict)
