"""The LIBERO-Safety-style study (§5.3): task-failure ranking, selective risk and event-aligned ranking.

One frozen policy + JCAC artifact, fixed H_e execution, on the ``libero-safety`` suite.
The plan (``"study": "libero-safety"``) is declared and locked like the stress study's
(:func:`fabrivla_rl.pipelines.stress.declare`): policy, calibration and plan fingerprints
in ``<out>/lock.json`` before anything runs. Then:

1. a **development run** on the ``dev`` layouts (``<out>/dev``) chooses the event window
   (the one of ``windows`` with the largest event-window AUROC; the middle one when the
   dev run has no valid event) and freezes it in ``<out>/window.json``;
2. the **confirmation run** on disjoint ``test`` layouts (``<out>/run``), ``rollouts``
   rollouts per configuration (task, initial state) with different noise seeds;
3. the report (:func:`fabrivla_rl.studies.libero_safety.libero_safety_report`): primary
   score = the largest radius over the first five decisions, its AUROC for task failure,
   the selective-risk curve, the concordance within configurations and the event-aligned
   AUROC at every window, the frozen one named primary.

Both runs are resumable run buffers; re-running the command finishes what is missing.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.pipelines.declared import lock_and_load
from fabrivla_rl.pipelines.stress import StressPlan

WINDOW_FILE = "window.json"


@dataclass(frozen=True)
class LiberoSafetyPlan(StressPlan):
    """A declared LIBERO-Safety-style study.

    Examples:
        >>> plan = LiberoSafetyPlan("docs/libero_safety", "docs/libero_policy/checkpoint",
        ...                         "docs/libero_policy/jcac/calibration_transformer.json", episodes=30, rollouts=2)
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
        from fabrivla_rl.pipelines.declared import read_plan_file

        data = dict(read_plan_file(path) if data is None else data)
        data["windows"] = tuple(data.get("windows", cls.windows))
        return super().load(path, data)


def _run(plan: LiberoSafetyPlan, loaded, split: str, episodes: int, rollouts: int, out: Path, progress, say):
    from fabrivla_rl.collectors import build_plan
    from fabrivla_rl.pipelines.collection import run_plan

    run_plan_ = build_plan(
        loaded.suite,
        plan.tasks,
        episodes,
        splits=(split,),
        conditions=plan.conditions,
        first_episode=plan.first_episode,
        rollouts=rollouts,
    )
    config = plan.collect_config()
    t0 = time.perf_counter()
    run_plan(run_plan_, out, loaded, config, progress=progress, say=say)
    return time.perf_counter() - t0


def freeze_window(plan: LiberoSafetyPlan, lock: dict, say=print) -> dict:
    """Choose the event window on the dev run and write ``window.json`` (or read it: never re-chosen)."""
    from fabrivla_rl.studies.libero_safety import event_study, load_rollouts

    path = Path(plan.out) / WINDOW_FILE
    if path.exists():
        frozen = json.loads(path.read_text())
        if frozen.get("plan") != lock["fingerprints"]["plan"]:
            raise DataError(f"{path} was frozen for another plan; declare a new study in another directory")
        return frozen
    rollouts = load_rollouts(Path(plan.out) / "dev")
    per_window = {w: event_study(rollouts, w, n_boot=plan.n_boot, seed=plan.seed) for w in plan.windows}
    defined = {w: r["auroc"]["auroc"] for w, r in per_window.items() if r["auroc"]["defined"]}
    if defined:
        window, why = max(defined, key=lambda w: (defined[w], -w)), "largest dev event-window AUROC"
    else:
        window = sorted(plan.windows)[len(plan.windows) // 2]
        why = "no valid event in the dev run: the middle window, declared as the fallback"
    frozen = {
        "plan": lock["fingerprints"]["plan"],
        "window": int(window),
        "why": why,
        "dev": {
            str(w): {"auroc": r["auroc"].get("auroc"), "valid_events": r["valid_events"], "events": r["events"]}
            for w, r in per_window.items()
        },
    }
    path.write_text(json.dumps(frozen, indent=2))
    say(f"froze the event window at {window} control steps ({why}) in {path}")
    return frozen


def run_libero_safety(plan: LiberoSafetyPlan, *, progress: bool = True, say=print) -> dict:
    """Declare (or check) the study, run dev → freeze the window → confirmation, write the report."""
    from fabrivla_rl.studies.libero_safety import libero_safety_report

    t0 = time.perf_counter()
    study = lock_and_load(plan, say)  # any suite; events need a constraint monitor
    loaded, lock = study.policy, study.record
    out = Path(plan.out)
    dev_s = _run(plan, loaded, plan.dev_split, plan.dev_episodes, plan.dev_rollouts, out / "dev", progress, say)
    window = freeze_window(plan, lock, say)
    run_s = _run(plan, loaded, plan.split, plan.episodes, plan.rollouts, out / "run", progress, say)
    report = libero_safety_report(
        plan, lock, window, seconds={"dev_run": dev_s, "confirmation_run": run_s, "total": time.perf_counter() - t0}
    )
    say(f"libero-safety study done in {time.perf_counter() - t0:.0f} s; report in {plan.out}/libero_safety_report.md")
    return report
