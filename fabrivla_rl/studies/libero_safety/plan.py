"""The LIBERO-Safety-style study (§5.3): task-failure ranking, selective risk and event-aligned ranking.

One frozen policy + JCAC artifact, fixed H_e execution, on the ``libero-safety`` suite.
The plan (``"study": "libero-safety"``) is declared and locked like the stress study's
(:func:`fabrivla_rl.studies.declared.declare`): policy, calibration and plan fingerprints
in ``<out>/lock.json`` before anything runs. Then:

1. a **development run** on the ``dev`` layouts (``<out>/dev``) chooses the event window
   (the one of ``windows`` with the largest event-window AUROC; the middle one when the
   dev run has no valid event) and freezes it in ``<out>/window.json``;
2. the **confirmation run** on disjoint ``test`` layouts (``<out>/run``), ``rollouts``
   rollouts per configuration (task, initial state) with different noise seeds;
3. the report (:func:`fabrivla_rl.studies.libero_safety.report.libero_safety_report`): primary
   score = the largest radius over the first five decisions, its AUROC for task failure,
   the selective-risk curve, the concordance within configurations and the event-aligned
   AUROC at every window, the frozen one named primary.

Both runs are resumable run buffers; re-running the command finishes what is missing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.studies.declared import DeclaredPlan


@dataclass(frozen=True)
class LiberoSafetyPlan(DeclaredPlan):
    """A declared LIBERO-Safety-style study.

    Examples:
        >>> plan = LiberoSafetyPlan("artifacts/libero_safety_rebuilt", "artifacts/libero_policy/checkpoint",
        ...                         "artifacts/libero_policy/jcac_rebuilt/calibration_transformer.json", episodes=30, rollouts=2)
        >>> plan.windows, plan.first_k
        ((10, 25, 50), 5)
    """

    STUDY: ClassVar[str] = "libero-safety"

    tasks: str = "safety"
    split: str = "test"
    episodes: int = 30  # configurations (initial states) per task in the confirmation run
    rollouts: int = 2  # rollouts per configuration, different noise seeds
    dev_split: str = "dev"
    dev_episodes: int = 10
    dev_rollouts: int = 2
    windows: tuple[int, ...] = (10, 25, 50)
    coverage_episodes: int = 0

    def __post_init__(self):
        super().__post_init__()
        if self.rollouts < 1 or self.dev_rollouts < 1 or self.dev_episodes < 1:
            raise ConfigurationError("rollouts, dev_rollouts and dev_episodes must be >= 1")
        if not self.windows or min(self.windows) < 1:
            raise ConfigurationError(f"event windows are positive numbers of control steps, got {list(self.windows)}")
        if self.split == self.dev_split:
            raise ConfigurationError("the development and confirmation runs need disjoint splits")

    def to_dict(self) -> dict:
        d = super().to_dict()
        d["windows"] = list(self.windows)
        return d

    @classmethod
    def load(cls, path, data: dict | None = None) -> LiberoSafetyPlan:
        from fabrivla_rl.studies.declared import read_plan_file

        data = dict(read_plan_file(path) if data is None else data)
        data["windows"] = tuple(data.get("windows", cls.windows))
        return super().load(path, data)
