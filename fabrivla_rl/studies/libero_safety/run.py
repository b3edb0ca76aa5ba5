"""Running a declared LIBERO-safety study: the development run, the frozen window, the confirmation run."""

from __future__ import annotations

import json
import time
from pathlib import Path

from fabrivla_rl.errors import DataError
from fabrivla_rl.studies.declared import lock_and_load
from fabrivla_rl.studies.libero_safety.plan import LiberoSafetyPlan

WINDOW_FILE = "window.json"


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
    from fabrivla_rl.studies.libero_safety.report import event_study, load_rollouts

    path = Path(plan.out) / WINDOW_FILE
    if path.exists():
        frozen = json.loads(path.read_text())
        migrated_from = lock.get("migration", {}).get("plan", {}).get("from")  # frozen before the lock moved
        if frozen.get("plan") not in (lock["fingerprints"]["plan"], migrated_from):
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
    from fabrivla_rl.studies.libero_safety.report import libero_safety_report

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
