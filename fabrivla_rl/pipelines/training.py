"""Training a FabriVLA policy end to end, with its checks (the ``train`` command).

samples from a demonstration dataset -> :func:`~fabrivla_rl.policies.fabrivla.train.train`
-> held-out executed-prefix error beside a per-task mean-chunk baseline -> closed-loop
success on the trained tasks (optional) -> ``train.json``, written once.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from fabrivla_rl.data import DemoDataset, RunBuffer
from fabrivla_rl.data.atomic import SETTING_DEFAULTS
from fabrivla_rl.policies.fabrivla.train import Launch, TrainConfig


@dataclass
class TrainRequest:
    data: str
    out: str
    config: str = "small"
    policy_class: str = "fabrivla"  # or "tinyvla" (fabrivla_rl.pipelines.tinyvla_training)
    action_noise: float | None = None  # TinyVLA only: noise on its executed prefix (None: the class default)
    tasks: str | None = None  # restrict to these tasks (default: all in the dataset)
    backbone: str | None = None
    action_source: str = "executed"
    heldout: str | None = None
    eval_episodes: int = 0
    train: TrainConfig = field(default_factory=TrainConfig)
    resume: bool = False
    launch: Launch = field(default_factory=Launch)  # device, accumulation, data workers (not the run's identity)
    architecture: dict = field(
        default_factory=dict
    )  # ablation switches: {"fusion": False}, {"gated_self_attention": False}
    euler_steps: int | None = None  # N the policy samples with (config.json); training never reads it
    init_from: str | None = None  # a checkpoint to fine-tune (its config and normalisers are kept)
    prediction: str | None = None  # the head's output: "velocity" (paper) or "clean" (default: the preset's)
    clean_bound: float | None = None  # bound the clean output by B (HeadConfig.clean_bound); a fine-tune may set it
    labels: tuple[str, ...] = ()  # DAgger label directories (fabrivla_rl.collectors.dagger) joined to the data


def train_policy(request: TrainRequest, *, progress: bool = True, say=print) -> dict:
    """Train, check and record; returns the report also written to ``out/train.json``.

    Under ``torchrun`` every process trains; rank 0 alone runs the checks and writes the record.
    """
    from fabrivla_rl.data.writer_lock import exclusive_writer

    for dataset in (request.data, request.heldout):  # readable before the run directory exists
        if dataset is not None:
            DemoDataset(dataset).manifest()
    if request.policy_class == "tinyvla":
        from fabrivla_rl.pipelines.tinyvla_training import check_tinyvla_request, train_tinyvla_policy

        check_tinyvla_request(request)  # before the run directory exists
        with exclusive_writer(request.out):
            return train_tinyvla_policy(request, progress=progress, say=say)
    if request.policy_class != "fabrivla":
        from fabrivla_rl.errors import ConfigurationError

        raise ConfigurationError(
            f"unknown policy class {request.policy_class!r}; use fabrivla or tinyvla", settings=("policy_class",)
        )
    if request.action_noise is not None:
        from fabrivla_rl.errors import ConfigurationError

        raise ConfigurationError(
            "action_noise applies to --policy-class tinyvla only (FabriVLA samples its own noise)",
            settings=("action_noise",),
        )
    import contextlib

    # one writer per run directory; under torchrun the first process holds it for all of them
    lock = exclusive_writer(request.out) if int(os.environ.get("RANK", "0")) == 0 else contextlib.nullcontext()
    with lock:
        return _train_fabrivla(request, progress, say)


def _train_fabrivla(request: TrainRequest, progress: bool, say) -> dict:
    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.policies.fabrivla import FabriVLAPolicy, load_policy, preset
    from fabrivla_rl.policies.fabrivla.config import for_suite
    from fabrivla_rl.policies.fabrivla.data import build_samples
    from fabrivla_rl.policies.fabrivla.evaluation import mean_chunk_baseline_error, policy_prefix_error
    from fabrivla_rl.policies.fabrivla.tokenizer import make_tokenizer
    from fabrivla_rl.policies.fabrivla.train import train
    from fabrivla_rl.policies.fabrivla.train_logs import record_heldout

    data = DemoDataset(request.data)
    suite = get_suite(data.suite)
    init = None
    if request.init_from:
        init = load_policy(request.init_from)
        config = init.config
        if config.suite != data.suite:
            from fabrivla_rl.errors import ConfigurationError

            raise ConfigurationError(f"{request.init_from} is a {config.suite} policy; {request.data} is {data.suite}")
        frames = (SETTING_DEFAULTS | data.manifest()["settings"])["render_preset"]
        if frames != config.render_preset:
            from fabrivla_rl.errors import ConfigurationError

            raise ConfigurationError(
                f"{request.init_from} was trained on '{config.render_preset}' frames; "
                f"{request.data} has '{frames}' frames"
            )
        config.training = {}
    else:
        config = for_suite(preset(request.config, backbone_path=request.backbone), data.suite)
        config.render_preset = (SETTING_DEFAULTS | data.manifest()["settings"])["render_preset"]
    apply_architecture(config, request.architecture)
    if request.prediction is not None:
        # A fine-tune may re-parameterise the head (velocity -> clean chunk): the backbone and the head's
        # features carry over and its last layers relearn what the output means (docs/policies_v2.md §9).
        config.head.prediction = request.prediction
        config.__post_init__()
    if request.clean_bound is not None:
        config.head.clean_bound = float(request.clean_bound)
        config.__post_init__()
    if request.euler_steps is not None:
        if request.euler_steps < 1:
            from fabrivla_rl.errors import ConfigurationError

            raise ConfigurationError(f"euler_steps must be >= 1, got {request.euler_steps}", settings=("euler_steps",))
        config.euler_steps = int(request.euler_steps)
    tokenizer = make_tokenizer(config)
    tasks = suite.resolve_tasks(request.tasks) if request.tasks else None
    samples = build_samples(data, config.head.horizon, config.cameras, config.state_dim, request.action_source, tasks)
    if request.labels:
        from fabrivla_rl.collectors.dagger import load_labels
        from fabrivla_rl.policies.fabrivla.data import concat_samples

        samples = concat_samples([samples, *(load_labels(d, data.suite) for d in request.labels)], config.state_dim)
    report = train(
        config,
        samples,
        tokenizer,
        request.out,
        request.train,
        resume=request.resume,
        progress=progress,
        launch=request.launch,
        init=init,
    )
    if report.pop("rank"):
        return report
    say(
        f"trained {report['step']} steps in {report['seconds']:.0f} s on {report['samples']} samples: "
        f"loss {report['first_loss']:.4f} -> {report['final_loss_mean_last_50']:.4f}"
    )
    checkpoint = Path(request.out) / "checkpoint"
    report |= {"suite": data.suite, "data": str(request.data), "config": request.config}
    if request.heldout or request.eval_episodes:
        from fabrivla_rl.policies.device import resolve_device

        model = load_policy(checkpoint).to(resolve_device(request.launch.device))
    if request.heldout:
        test = build_samples(
            DemoDataset(request.heldout),
            config.head.horizon,
            config.cameras,
            config.state_dim,
            request.action_source,
            tasks,
        )
        policy_error = policy_prefix_error(model, tokenizer, test)
        record_heldout(report, policy_error, mean_chunk_baseline_error(samples, test, config.n_exec), request, say)
        report["steps_curve"] = validate_steps(model, tokenizer, test, checkpoint, request.heldout, say)
    if request.eval_episodes:
        from fabrivla_rl.collectors import CollectConfig, build_plan, collect

        run_dir = Path(request.out) / "closed_loop"
        shutil.rmtree(run_dir, ignore_errors=True)  # a new checkpoint: earlier episodes do not count
        size = data.manifest()["settings"]["image_size"]
        plan = build_plan(data.suite, samples.task_names(), request.eval_episodes)
        collect(
            plan,
            run_dir,
            FabriVLAPolicy(model, tokenizer),
            CollectConfig(
                n_exec=config.n_exec,
                cameras=config.cameras,
                image_size=size,
                policy=str(checkpoint),
                render_preset=config.render_preset,
            ),
            progress=progress,
        )
        rates = success_rates(RunBuffer(run_dir))
        report["closed_loop_success"] = rates
        say("closed-loop success (eval split): " + ", ".join(f"{t} {r:.2f}" for t, r in rates.items()))
    (Path(request.out) / "train.json").write_text(json.dumps(report, indent=2))
    return report


def validate_steps(model, tokenizer, test, checkpoint: Path, heldout: str, say=print) -> dict:
    """The held-out error by Euler step count N, recorded in the checkpoint's ``config.json``
    (``training.validation``) with the N it samples at; warns when the error grows with N.

    The checkpoint's fingerprint digests ``config.json``, so what is recorded here is the same
    wherever the run directory is: the held-out path is relative to the checkpoint."""
    from fabrivla_rl.policies.fabrivla.checkpoint import CONFIG as CONFIG_FILE
    from fabrivla_rl.policies.fabrivla.config import FabriVLAConfig
    from fabrivla_rl.policies.fabrivla.evaluation import CURVE_STEPS, RAW_LIMIT, curve_rises, steps_curve

    n = model.config.euler_steps
    steps = sorted(set(CURVE_STEPS) | {n})
    curve = steps_curve(model, tokenizer, test, steps)
    say(
        "held-out prefix MAE by Euler steps N: "
        + ", ".join(f"N={k} {row['prefix_mae']:.4f}" for k, row in curve.items())
        + f"; raw entries beyond ±{RAW_LIMIT} at N={n}: {curve[n]['raw_beyond']:.2%}"
    )
    rises = n >= 5 and curve_rises(curve, n)
    if rises:
        say(
            f"warning: the held-out error at the policy's N={n} is more than 10 % above the best over N >= 5 "
            "(the sampled flow drifts; see docs/policies_v2.md)"
        )
    config = FabriVLAConfig.load(checkpoint / CONFIG_FILE)
    config.training = config.training | {
        "validation": {  # the held-out path relative to the checkpoint: the fingerprint must not name the machine
            "heldout": os.path.relpath(Path(heldout).resolve(), checkpoint.resolve()),
            "euler_steps": n,
            "rises_with_n": bool(rises),
            "prefix_mae_by_n": {str(k): row["prefix_mae"] for k, row in curve.items()},
            "raw_beyond_by_n": {str(k): row["raw_beyond"] for k, row in curve.items()},
        }
    }
    config.save(checkpoint / CONFIG_FILE)
    return {str(k): row for k, row in curve.items()}


#: The §5.4 ablation switches a training request may set, and where they live in the config.
ARCHITECTURE_SWITCHES = ("fusion", "gated_self_attention")


def apply_architecture(config, switches: dict) -> None:
    """Set the ablation switches on a FabriVLA config (unknown names are refused)."""
    from fabrivla_rl.errors import ConfigurationError

    unknown = set(switches) - set(ARCHITECTURE_SWITCHES)
    if unknown:
        raise ConfigurationError(
            f"unknown architecture switch(es) {sorted(unknown)}; use {', '.join(ARCHITECTURE_SWITCHES)}"
        )
    if "fusion" in switches:
        config.fusion = bool(switches["fusion"])
    if "gated_self_attention" in switches:
        config.head.gated_self_attention = bool(switches["gated_self_attention"])


def success_rates(buffer: RunBuffer) -> dict[str, float]:
    """Success rate per task of a run's episode table (episodes that failed to run count as failures)."""
    flags: dict[str, list[bool]] = {}
    for row in buffer.episode_rows():
        flags.setdefault(row.task, []).append(row.success)
    return {task: sum(f) / len(f) for task, f in flags.items()}
