"""JCAC calibration of a frozen policy on expert-state decisions (the ``calibrate`` command).

Decisions are cached under ``out/decisions/<split>`` and reused only when they were made by
the same policy (checkpoint fingerprint, which includes H_e) on the same dataset. Every
calibration artifact records the policy's fingerprint, so ``collect --jcac`` refuses to
attach it to another checkpoint.
"""

from __future__ import annotations

from pathlib import Path

from fabrivla_rl.data import DemoDataset
from fabrivla_rl.errors import DataError

SPLITS = ("scale_fit", "dev", "calibration", "test")


def calibrate_policy(
    policy: str,
    datasets: dict[str, str],
    out,
    *,
    alpha: float = 0.1,
    sigma_min: float = 1e-3,
    epochs: int = 200,
    n_exec: int | None = None,
    progress: bool = True,
    say=print,
) -> dict:
    """``datasets``: split (scale_fit, dev, calibration, test) -> demonstration dataset directory."""
    from fabrivla_rl.policies.jcac.conformal import exact_alpha
    from fabrivla_rl.policies.jcac.decisions import cached_decisions
    from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig
    from fabrivla_rl.policies.loading import load_collection_policy, policy_factory
    from fabrivla_rl.studies.jcac.report import run_calibration_study

    exact_alpha(alpha)
    out = Path(out)
    suite = None if policy_factory(policy) is None else DemoDataset(datasets["scale_fit"]).suite  # not a checkpoint
    loaded = load_collection_policy(policy, suite=suite, n_exec=n_exec)
    tables, task_tables = {}, set()
    for split in SPLITS:
        dataset = DemoDataset(datasets[split])
        meta = {"split": split, "policy": str(policy), "policy_fingerprint": loaded.fingerprint}
        tables[split], reused = cached_decisions(
            loaded.module, dataset, loaded.n_exec, out / "decisions" / split, meta, progress=progress
        )
        task_tables.add(tuple(dataset.tasks))
        if reused:
            say(f"{split}: reusing {len(tables[split])} decisions of this policy in {out / 'decisions' / split}")
    if len(task_tables) != 1:
        raise DataError("the four datasets come from different suites (task tables differ)")
    context, state = tables["scale_fit"]["context"].shape[-1], tables["scale_fit"]["state"].shape[-1]
    d = tables["scale_fit"]["prefix"].shape[-1]
    base = ScaleHeadConfig(
        context_dim=context, state_dim=state, n_exec=loaded.n_exec, action_dim=d, sigma_min=sigma_min
    )
    return run_calibration_study(
        tables,
        alpha,
        out,
        base,
        tasks=list(task_tables.pop()),
        policy_fingerprint=loaded.fingerprint,
        epochs=epochs,
        progress=progress,
    )
