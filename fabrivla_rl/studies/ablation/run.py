"""Running the component ablation: train every variant and seed (resumable), then the report."""

from __future__ import annotations

import json
from pathlib import Path

from fabrivla_rl.studies.ablation.plan import VARIANTS, AblationPlan


def run_ablation(plan: AblationPlan, *, progress: bool = True, say=print) -> dict:
    """Train (or reuse) every variant × seed, then write the paired report."""
    from fabrivla_rl.pipelines.training import TrainRequest, train_policy
    from fabrivla_rl.policies.fabrivla.train import Launch, recipe
    from fabrivla_rl.studies.ablation.report import ablation_report

    out = Path(plan.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "plan.json").write_text(json.dumps(plan.to_dict(), indent=2))
    jobs = [(v, s) for s in plan.seeds for v in plan.variants]
    for i, (variant, seed) in enumerate(jobs, 1):
        run = plan.run_dir(variant, seed)
        if (run / "train.json").exists():
            say(f"[{i}/{len(jobs)}] {variant}, seed {seed}: trained already ({run})")
            continue
        say(f"[{i}/{len(jobs)}] training {variant}, seed {seed} -> {run}")
        cfg = recipe(plan.config, steps=plan.steps, batch_size=plan.batch_size, lr=plan.lr, seed=seed)
        request = TrainRequest(
            data=plan.data,
            out=str(run),
            config=plan.config,
            heldout=plan.heldout,
            eval_episodes=plan.eval_episodes,
            train=cfg,
            launch=Launch(),
            architecture=VARIANTS[variant],
            resume=(run / "checkpoint").exists(),
        )
        train_policy(request, progress=progress, say=say)
    return ablation_report(plan)
