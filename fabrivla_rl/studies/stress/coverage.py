"""JCAC coverage on held-out expert states under each static perturbation of a stress plan."""

from __future__ import annotations

from pathlib import Path

from fabrivla_rl.analysis.calibration_metrics import joint_inside, wilson_interval


def coverage_under_conditions(plan, frozen, *, progress: bool = True, say=print) -> dict:
    """JCAC joint coverage on ``plan.coverage_episodes`` test-split expert states per task, per static condition.

    ``frozen``: the plan's policy loaded without JCAC (the decisions need no radius; the
    frozen head and q̂ are applied here).
    """
    import torch

    from fabrivla_rl.collectors.expert_states import ExpertStateBuild, build_expert_state_decisions
    from fabrivla_rl.envs.conditions import perturbs_dynamics
    from fabrivla_rl.envs.rendering import preset_for
    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.policies.loading import load_jcac

    if plan.coverage_episodes == 0:
        return {}
    head, calibration, _ = load_jcac(plan.jcac, frozen.fingerprint)
    tasks = tuple(get_suite(frozen.suite).resolve_tasks(plan.tasks))
    out = {}
    for condition in plan.conditions:
        if perturbs_dynamics(condition):
            out[condition] = {
                "applies": False,
                "why": "perturbs the dynamics; an expert state and its reference "
                "prefix are unchanged, so the clean coverage applies",
            }
            continue
        build = ExpertStateBuild(
            frozen.suite,
            tasks,
            "test",
            plan.coverage_episodes,
            n_exec=frozen.n_exec,
            cameras=tuple(frozen.cameras),
            image_size=plan.image_size,
            render_preset=preset_for(frozen.render_preset),
            condition=condition,
        )
        table = build_expert_state_decisions(
            frozen,
            build,
            Path(plan.out) / "expert_states" / condition,
            workers=plan.workers,
            progress=progress,
            say=say,
        )
        with torch.no_grad():
            sigma = head(table["prefix"], table["context"], table["state"])
        radius = calibration.radius(sigma).numpy()
        inside = joint_inside(radius, (table["reference"] - table["prefix"]).abs().numpy())
        lo, hi = wilson_interval(int(inside.sum()), len(inside))
        out[condition] = {
            "applies": True,
            "n": int(len(inside)),
            "coverage": float(inside.mean()),
            "wilson95": [lo, hi],
            "mean_radius": float(radius.mean()),
        }
    return out
