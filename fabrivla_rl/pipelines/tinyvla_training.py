"""``fabrivla-rl train --policy-class tinyvla``: TorchRL's TinyVLA trained end to end, with its checks.

samples from a demonstration dataset (the suite's cameras, stacked) ->
:func:`~fabrivla_rl.policies.tinyvla.train.train_tinyvla` -> held-out executed-prefix error
beside the per-task mean-chunk baseline -> ``train.json``. The checkpoint
(``OUT/checkpoint``: ``tinyvla.json`` + ``model.safetensors``) is a ``--policy`` for every
collector, ``jcac-design`` / ``jcac-study`` and the studies, like a FabriVLA one.
"""

from __future__ import annotations

import json
from pathlib import Path

from fabrivla_rl.data import DemoDataset
from fabrivla_rl.data.atomic import SETTING_DEFAULTS
from fabrivla_rl.errors import ConfigurationError

#: FabriVLA's settings, which a TinyVLA run refuses instead of ignoring (field -> its default).
FABRIVLA_ONLY = {
    "backbone": None,
    "euler_steps": None,
    "init_from": None,
    "prediction": None,
    "clean_bound": None,
    "labels": (),
    "eval_episodes": 0,
}


def check_tinyvla_request(request) -> None:
    given = [name for name, default in FABRIVLA_ONLY.items() if getattr(request, name) != default]
    train = request.train
    given += [name for name in ("freeze_vision", "freeze_text", "freeze_head", "bf16") if getattr(train, name)]
    if request.launch.accumulate != 1 or request.launch.data_workers != 0:
        given.append("accumulate/data_workers")
    if given:
        raise ConfigurationError(
            f"{', '.join(given)} apply to FabriVLA only; a --policy-class tinyvla run does not take them",
            settings=tuple(given),
        )


def train_tinyvla_policy(request, *, progress: bool = True, say=print) -> dict:
    """Train, check and record a TinyVLA; returns the report also written to ``out/train.json``."""
    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.policies.fabrivla.data import build_samples
    from fabrivla_rl.policies.fabrivla.evaluation import mean_chunk_baseline_error
    from fabrivla_rl.policies.tinyvla.checkpoint import TinyVLAConfig
    from fabrivla_rl.policies.tinyvla.evaluation import tinyvla_prefix_error
    from fabrivla_rl.policies.tinyvla.train import train_tinyvla

    check_tinyvla_request(request)
    data = DemoDataset(request.data)
    suite = get_suite(data.suite)
    embodiment = suite.embodiment
    from fabrivla_rl.policies.fabrivla.config import for_suite, preset

    horizon = for_suite(preset("small"), data.suite).head.horizon  # FabriVLA's chunk for this suite: the same H
    cfg = TinyVLAConfig(
        suite=data.suite,
        cameras=tuple(suite.cameras),
        action_dim=embodiment.action_dim,
        state_dim=embodiment.state_dim,
        chunk_size=horizon,
        n_exec=embodiment.n_exec,
        render_preset=(SETTING_DEFAULTS | data.manifest()["settings"])["render_preset"],
        **({} if request.action_noise is None else {"action_noise_std": float(request.action_noise)}),
    )
    tasks = suite.resolve_tasks(request.tasks) if request.tasks else None
    samples = build_samples(data, horizon, cfg.cameras, cfg.state_dim, request.action_source, tasks)
    report = train_tinyvla(
        cfg, samples, request.out, request.train, resume=request.resume, progress=progress, launch=request.launch
    )
    say(
        f"trained a TinyVLA {report['step']} steps in {report['seconds']:.0f} s on {report['samples']} samples: "
        f"loss {report['first_loss']:.4f} -> {report['final_loss_mean_last_50']:.4f}"
    )
    report |= {"suite": data.suite, "data": str(request.data), "policy_class": "tinyvla"}
    if request.heldout:
        from fabrivla_rl.policies.fabrivla.train_logs import record_heldout
        from fabrivla_rl.policies.tinyvla.checkpoint import load_tinyvla

        policy, _ = load_tinyvla(Path(request.out) / "checkpoint")
        test = build_samples(
            DemoDataset(request.heldout), horizon, cfg.cameras, cfg.state_dim, request.action_source, tasks
        )
        baseline = mean_chunk_baseline_error(samples, test, cfg.n_exec)
        record_heldout(report, tinyvla_prefix_error(policy, test), baseline, request, say)
    (Path(request.out) / "train.json").write_text(json.dumps(report, indent=2))
    return report
