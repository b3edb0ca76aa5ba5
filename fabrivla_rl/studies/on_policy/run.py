"""Running a declared on-policy JCAC study: per condition, calibration, test and ranking runs, then q̂.

On disk (every run resumable)::

    <out>/runs/<condition>/{calibration,test,ranking}   run buffers (decision + episode tables)
    <out>/calibration_on_policy_<condition>.json        the on-policy JCAC artifact of the condition
    <out>/calibration_scores.json                       the expert-state set's calibration scores (ACI)
    <out>/runs/timing.json                              wall time of the episodes run, per run
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from fabrivla_rl.studies.on_policy.plan import PARTS, OnPolicyPlan, artifact_path, run_path


def part_config(plan: OnPolicyPlan, part: str):
    """Calibration and test episodes stop at their drawn decision; ranking episodes run out, referenced throughout."""
    if part == "ranking":
        return plan.collect_config(reference_fraction=1.0)
    return plan.collect_config(drawn_window=plan.window, stop_at_drawn=True)


def calibrate_condition(plan: OnPolicyPlan, condition: str, loaded, suite) -> object:
    """The condition's on-policy artifact from its calibration run (written once, then read)."""
    from fabrivla_rl.artifacts import resolve
    from fabrivla_rl.data import RunBuffer
    from fabrivla_rl.policies.jcac.conformal import Calibration
    from fabrivla_rl.policies.jcac.on_policy import calibrate_on_policy, drawn_rows
    from fabrivla_rl.policies.loading import jcac_head_dir

    path = artifact_path(plan, condition)
    expert = Calibration.load(resolve(plan.jcac))
    rows = drawn_rows(RunBuffer(run_path(plan, condition, "calibration")).decisions(), plan.window)
    test = drawn_rows(RunBuffer(run_path(plan, condition, "test")).decisions(), plan.window)
    artifact = calibrate_on_policy(
        rows,
        expert.alpha,
        tasks=suite.tasks,
        condition=condition,
        window=plan.window,
        head=str(jcac_head_dir(str(resolve(plan.jcac)), expert)),
        policy_fingerprint=loaded.fingerprint,
        test_rows=test,
    )
    artifact.save(path)
    return artifact


REFIT_HEAD = "heads/transformer"  # under <out>: the scale head refit on on-policy fit episodes


def refit_artifacts(plan: OnPolicyPlan, study, suite, timing: dict, timing_path: Path, progress: bool, say) -> dict:
    """The scale head refit on clean on-policy fit episodes, and each condition's q̂ under it.

    Fit episodes run the window out (K decisions, a reference at every one) on their own layouts;
    the head has the expert-state set's architecture (and its design's fit settings) and is fitted once.
    """
    from fabrivla_rl.artifacts import resolve
    from fabrivla_rl.collectors import build_plan
    from fabrivla_rl.data import RunBuffer
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.policies.jcac import load_head
    from fabrivla_rl.policies.jcac.conformal import Calibration
    from fabrivla_rl.policies.jcac.design import HeadDesign
    from fabrivla_rl.policies.jcac.on_policy import calibrate_on_policy, drawn_rows, fit_on_policy_head, rescored
    from fabrivla_rl.policies.loading import jcac_head_dir

    if not plan.fit_episodes:
        return {}
    loaded = study.policy
    run = build_plan(
        loaded.suite, plan.tasks, plan.fit_episodes, splits=(plan.split,), first_episode=plan.fit_first_episode
    )
    config = plan.collect_config(reference_fraction=1.0, max_episode_steps=plan.window * loaded.n_exec)
    say(f"nominal / fit: {len(run)} episodes, {plan.window} decisions each at most, a reference at every one")
    summary = run_plan(run, run_path(plan, "nominal", "fit"), loaded, config, progress, say)
    if summary["ran"]:
        entry = timing.setdefault("nominal/fit", {"seconds": 0.0, "episodes": 0})
        entry["seconds"] += summary["seconds"]
        entry["episodes"] += summary["ran"]
        timing_path.write_text(json.dumps(timing, indent=2))
    head_dir = Path(plan.out) / REFIT_HEAD
    if not (head_dir / "head.json").exists():
        table = RunBuffer(run_path(plan, "nominal", "fit")).decisions()
        expert_path = resolve(plan.jcac)
        _, cfg = load_head(jcac_head_dir(str(expert_path), Calibration.load(expert_path)))  # the same architecture
        design_path = expert_path.parent / "head_design.json"
        fit = HeadDesign.load(design_path).fit if design_path.exists() else {"seed": plan.seed}
        _, history, n_fit, n_dev = fit_on_policy_head(table, cfg, fit, head_dir, seed=plan.seed)
        (head_dir / "fit.json").write_text(
            json.dumps({"fit_decisions": n_fit, "dev_decisions": n_dev, "epochs": len(history["dev"])}, indent=2)
        )
        say(f"refit the scale head on {n_fit} on-policy decisions (dev {n_dev}) in {len(history['dev'])} epochs")
    head, _ = load_head(head_dir)
    artifacts = {}
    for condition in plan.conditions:
        rows = rescored(drawn_rows(RunBuffer(run_path(plan, condition, "calibration")).decisions(), plan.window), head)
        test = drawn_rows(RunBuffer(run_path(plan, condition, "test")).decisions(), plan.window)
        artifact = calibrate_on_policy(
            rows,
            Calibration.load(resolve(plan.jcac)).alpha,
            tasks=suite.tasks,
            condition=condition,
            window=plan.window,
            head=str(head_dir),
            policy_fingerprint=study.frozen.fingerprint,
            test_rows=test,
            fit_ids=[f"{t}/{s}@nominal" for t, s in _fit_ids(plan, suite)],
        )
        artifact.save(refit_path(plan, condition))
        artifacts[condition] = artifact
    return artifacts


def _fit_ids(plan: OnPolicyPlan, suite):
    layouts = suite.layouts.split(plan.split)
    return [
        (task, layouts.seed(e))
        for task in suite.resolve_tasks(plan.tasks)
        for e in range(plan.fit_first_episode, plan.fit_first_episode + plan.fit_episodes)
    ]


def refit_path(plan: OnPolicyPlan, condition: str) -> Path:
    return Path(str(artifact_path(plan, condition)).replace("calibration_on_policy_", "calibration_on_policy_refit_"))


def run_replanning(plan: OnPolicyPlan, study, clean, timing: dict, timing_path: Path, progress: bool, say) -> dict:
    """Replanning runs on the clean ranking plan (same items, same seeds); returns each rule's trigger.

    The radius rule attaches the clean on-policy set (``clean``) and freezes its threshold, before
    it runs, as ``replan_quantile`` of the clean calibration run's decision max radii under that set.
    """
    import numpy as np

    from fabrivla_rl.collectors import build_plan
    from fabrivla_rl.data import RunBuffer
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.policies.loading import load_collection_policy

    rules = {}
    if not plan.replan_rules():
        return rules
    run = build_plan(
        study.policy.suite,
        plan.tasks,
        plan.replan_episodes or plan.size("nominal", "ranking"),
        splits=(plan.split,),
        first_episode=plan.episode_range("ranking").start,
    )
    for name in plan.replan_rules():
        if name == "replan-context":
            loaded, config = study.policy, plan.collect_config(replan_monitor=plan.replan_monitor)
            rules[name] = {"trigger": f"context monitor {plan.replan_monitor} flags the query"}
        else:
            sigma = RunBuffer(run_path(plan, "nominal", "calibration")).decisions()["sigma"].double()
            threshold = float(np.quantile((clean.q_hat * sigma.flatten(1).amax(1)).numpy(), plan.replan_quantile))
            loaded = load_collection_policy(plan.policy, jcac=str(artifact_path(plan, "nominal")))
            config = plan.collect_config(replan_threshold=threshold)
            rules[name] = {
                "trigger": f"on-policy max radius > {threshold:.3f} (q{plan.replan_quantile:g} of the clean "
                "calibration run's decisions)",
                "threshold": threshold,
            }
        config = type(config)(**{**config.__dict__, "replan_steps": plan.replan_steps})
        say(f"{name}: {rules[name]['trigger']}")
        summary = run_plan(run, run_path(plan, "nominal", name), loaded, config, progress, say)
        if summary["ran"]:
            entry = timing.setdefault(f"nominal/{name}", {"seconds": 0.0, "episodes": 0})
            entry["seconds"] += summary["seconds"]
            entry["episodes"] += summary["ran"]
            timing_path.write_text(json.dumps(timing, indent=2))
    return rules


def run_on_policy(plan: OnPolicyPlan, *, progress: bool = True, say=print) -> dict:
    """Declare (or check) the study, run every condition's three runs (resumable), calibrate, report."""
    from fabrivla_rl.collectors import build_plan
    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.studies.closed_loop.run import calibration_scores
    from fabrivla_rl.studies.declared import lock_and_load
    from fabrivla_rl.studies.on_policy.report import on_policy_report

    t0 = time.perf_counter()
    study = lock_and_load(plan, say)
    expert_scores = calibration_scores(plan, study.frozen.fingerprint)
    loaded, suite = study.policy, get_suite(study.policy.suite)
    timing_path = Path(plan.out) / "runs" / "timing.json"
    timing = json.loads(timing_path.read_text()) if timing_path.exists() else {}
    artifacts = {}
    for condition in plan.conditions:
        for part in PARTS:
            episodes = plan.size(condition, part)
            run = build_plan(
                loaded.suite,
                plan.tasks,
                episodes,
                splits=(plan.split,),
                conditions=(condition,),
                first_episode=plan.episode_range(part).start,
            )
            say(f"{condition} / {part}: {len(run)} episodes")
            summary = run_plan(run, run_path(plan, condition, part), loaded, part_config(plan, part), progress, say)
            if summary["ran"]:
                entry = timing.setdefault(f"{condition}/{part}", {"seconds": 0.0, "episodes": 0})
                entry["seconds"] += summary["seconds"]
                entry["episodes"] += summary["ran"]
                timing_path.parent.mkdir(parents=True, exist_ok=True)
                timing_path.write_text(json.dumps(timing, indent=2))
        artifacts[condition] = calibrate_condition(plan, condition, study.frozen, suite)
        say(f"{condition}: on-policy q̂ = {artifacts[condition].q_hat:.3f} from {artifacts[condition].n} decisions")
    refit = refit_artifacts(plan, study, suite, timing, timing_path, progress, say)
    thresholds = run_replanning(plan, study, artifacts["nominal"], timing, timing_path, progress, say)
    report = on_policy_report(
        plan,
        study.fingerprints,
        artifacts,
        expert_scores,
        timing,
        seconds=time.perf_counter() - t0,
        replanning=thresholds,
        refit=refit,
    )
    say(f"on-policy JCAC study done in {time.perf_counter() - t0:.0f} s; report in {plan.out}/on_policy_report.md")
    return report
