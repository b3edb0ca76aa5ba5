"""The ``fabrivla-rl`` command.

Errors a user can cause (:class:`~fabrivla_rl.errors.FabriVLAError`) print one line and
exit with status 2; an interrupted run exits with 130 and can be resumed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import fabrivla_rl  # noqa: F401  (selects the GL backend before torchrl imports mujoco)
from fabrivla_rl import faults
from fabrivla_rl.envs.suite import DEFAULT_SUITE
from fabrivla_rl.errors import FabriVLAError
from fabrivla_rl.options import (
    CONFIG_FILE_COMMANDS,
    add_config_file_options,
    add_options,
    apply_config_file,
    effective_settings,
    flag_message,
    request_from,
)


def _tasks(args: argparse.Namespace) -> int:
    from fabrivla_rl.envs import get_suite

    suite = get_suite(args.suite)
    for group, tasks in suite.groups.items():
        print(f"{group} ({len(tasks)})")
        for task in tasks:
            print(f"  {task:30s} {suite.instructions[task]}")
    return 0


def _cameras(text: str | None) -> tuple[str, ...] | None:
    return None if text is None else tuple(c for c in text.split(",") if c)


def _scene_mix(entries: list[str]) -> dict[str, tuple[str, ...]]:
    """``["lighting=day,night"]`` -> ``{"lighting": ("day", "night")}``."""
    from fabrivla_rl.errors import ConfigurationError

    mix = {}
    for entry in entries:
        setting, sep, values = entry.partition("=")
        if not sep or not setting:
            raise ConfigurationError(f"--scene {entry!r}: write SETTING=V1,V2 (e.g. lighting=day,night)")
        mix[setting] = tuple(v for v in values.split(",") if v)
    return mix


def _collect_demos(args: argparse.Namespace) -> int:
    from fabrivla_rl.collectors.demos import DemoConfig, collect_demos
    from fabrivla_rl.collectors.summary import to_markdown
    from fabrivla_rl.envs import get_suite

    config = request_from(
        DemoConfig,
        args,
        skip=DEMO_OPTIONS_BY_HAND,
        suite=args.suite,
        render_preset=args.render_preset,
        cameras=_cameras(args.cameras),
        scene_mix=_scene_mix(args.scene),
    )
    t0 = time.perf_counter()
    rows = collect_demos(config, args.out, progress=not args.no_progress)
    print(to_markdown(rows, f"Scripted-expert demonstrations ({config.split} split)", get_suite(args.suite)))
    print(f"wrote {args.out}/summary.md and summary.json in {time.perf_counter() - t0:.0f} s")
    return 0


#: DemoConfig settings whose options are written by hand: their command-line form is not the field's
#: (cameras: '' means none; scene_mix: repeated SETTING=V1,V2) or shared with other commands.
DEMO_OPTIONS_BY_HAND = ("cameras", "scene_mix", "suite", "render_preset", "extra")


def _params(args: argparse.Namespace) -> int:
    import torch

    from fabrivla_rl.policies.fabrivla import FabriVLA, count_parameters, preset

    config = preset(args.config)
    with torch.device("meta"):  # nothing is downloaded or allocated
        model = FabriVLA(config)
    counts = count_parameters(model)
    print(
        f"FabriVLA '{args.config}' (M={config.kept_layers}, m={config.shallow_layer}, L={config.head.blocks}, "
        f"H={config.head.horizon}, D={config.head.action_dim}, e={config.width})"
    )
    for name, n in counts.items():
        print(f"  {name:28s} {n:>14,d}  ({n / 1e6:8.2f} M)")
    return 0


def _train(args: argparse.Namespace) -> int:
    from fabrivla_rl.pipelines.train_command import TrainCommand
    from fabrivla_rl.pipelines.training import train_policy

    train_policy(request_from(TrainCommand, args).request(), progress=not args.no_progress)
    return 0


def _dagger(args: argparse.Namespace) -> int:
    from fabrivla_rl.pipelines.dagger import DaggerRequest, run_dagger

    request = request_from(DaggerRequest, args)
    run_dagger(request, progress=not args.no_progress)
    print(f"wrote {args.out}/dagger.md and dagger.json")
    return 0


def _steps_curve(args: argparse.Namespace) -> int:
    from fabrivla_rl.data import DemoDataset
    from fabrivla_rl.errors import ConfigurationError
    from fabrivla_rl.policies.fabrivla import load_policy
    from fabrivla_rl.policies.fabrivla.data import build_samples
    from fabrivla_rl.policies.fabrivla.evaluation import RAW_LIMIT, steps_curve
    from fabrivla_rl.policies.fabrivla.tokenizer import load_tokenizer

    try:
        steps = sorted({int(n) for n in args.steps.split(",") if n})
    except ValueError:
        raise ConfigurationError(f"--steps {args.steps!r}: write a comma list of positive integers") from None
    if not steps or steps[0] < 1:
        raise ConfigurationError(f"--steps {args.steps!r}: write a comma list of positive integers")
    model = load_policy(args.policy)
    cfg = model.config
    samples = build_samples(DemoDataset(args.heldout), cfg.head.horizon, cfg.cameras, cfg.state_dim)
    from fabrivla_rl.artifacts import resolve

    curve = steps_curve(model, load_tokenizer(resolve(args.policy) / "tokenizer"), samples, steps)
    print(f"| N | held-out prefix MAE | raw entries beyond ±{RAW_LIMIT} |\n|---|---|---|")
    for n, row in curve.items():
        print(
            f"| {n}{' (policy)' if n == cfg.euler_steps else ''} | {row['prefix_mae']:.4f} | {row['raw_beyond']:.2%} |"
        )
    if args.out:
        Path(args.out).write_text(
            json.dumps(
                {
                    "policy": args.policy,
                    "heldout": args.heldout,
                    "samples": len(samples),
                    "curve": {str(n): row for n, row in curve.items()},
                },
                indent=2,
            )
        )
    return 0


def _export_policy(args: argparse.Namespace) -> int:
    from fabrivla_rl.policies.fabrivla.export import export_policy

    result = export_policy(args.checkpoint, args.out, dtype=args.dtype, heldout=args.heldout)
    print(
        f"wrote {args.out} ({result['bytes'] / 2**20:.1f} MiB)"
        + (f"; held-out prefix MAE {result['mae_before']:.4f} -> {result['mae_after']:.4f}" if args.heldout else "")
    )
    return 0


def _export_lerobot(args: argparse.Namespace) -> int:
    from fabrivla_rl.data.lerobot.export import export_lerobot, source_kind
    from fabrivla_rl.envs import get_suite
    from fabrivla_rl.errors import ConfigurationError

    kind = source_kind(args.src)
    if kind == "demo_dataset":
        from fabrivla_rl.data import DemoDataset

        reference = DemoDataset(args.src).suite
    else:
        from fabrivla_rl.data import RunBuffer

        reference = RunBuffer(args.src).record()["suite"]
    try:  # the instructions become LeRobot's task strings; a suite that cannot be loaded keeps the task names
        suite = get_suite(reference)
        instructions, robot = dict(suite.instructions), suite.embodiment.name
        rate = getattr(suite.embodiment, "control_hz", None)
    except ConfigurationError as err:
        print(f"note: {err}; the task names are the LeRobot tasks", file=sys.stderr)
        instructions, robot, rate = None, None, None
    info = export_lerobot(
        args.src,
        args.out,
        fps=args.fps,
        control_hz=rate,
        repo_id=args.repo_id,
        instructions=instructions,
        robot_type=robot,
    )
    per = "control step" if kind == "demo_dataset" else "decision"
    print(
        f"wrote {args.out}: LeRobot {info['codebase_version']}, {info['total_episodes']} episodes, "
        f"{info['total_frames']} frames (one per {per}) at {info['fps']} fps"
    )
    return 0


def _episode_selection(text: str | None):
    """``"A:B"`` -> ``range(A, B)``; ``"0,3,7"`` -> those; ``None`` -> all."""
    from fabrivla_rl.errors import ConfigurationError

    if text is None:
        return None
    try:
        if ":" in text:
            start, stop = text.split(":")
            return range(int(start or 0), int(stop))
        return [int(e) for e in text.split(",") if e]
    except ValueError:
        raise ConfigurationError(f"--episodes {text!r}: write START:STOP or a comma list of episode indices") from None


def _import_lerobot(args: argparse.Namespace) -> int:
    from fabrivla_rl.data.lerobot.importer import import_lerobot, parse_key_map
    from fabrivla_rl.envs import get_suite

    suite = get_suite(args.suite)
    summary = import_lerobot(
        args.src,
        args.out,
        suite=args.suite,
        tasks=suite.tasks,
        instructions=suite.instructions,
        key_map=parse_key_map(args.map),
        task_map=parse_key_map(args.task),
        image_size=args.image_size,
        image_stride=args.image_stride,
        episodes=_episode_selection(args.episodes),
        split=args.split,
        state_dim=suite.embodiment.state_dim,
        action_dim=suite.embodiment.action_dim,
    )
    mapped = ", ".join(f"{k}={v}" for k, v in summary["key_map"].items())
    print(
        f"wrote {args.out}: {summary['episodes']} episodes, {summary['frames']} steps, cameras "
        f"{', '.join(summary['cameras'])} at {summary['image_size']}x{summary['image_size']} ({mapped})"
    )
    return 0


def _demo(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fabrivla_rl.errors import ConfigurationError
    from fabrivla_rl.studies.demo.plan import DemoRequest
    from fabrivla_rl.studies.demo.run import clear, run_demo

    if args.publish is not None:
        check_output_dir(args.publish, "--publish")
        if Path(args.publish).resolve() == Path(args.out).resolve():
            raise ConfigurationError("--publish must be another folder than --out (it replaces what is there)")
    if args.fresh:
        clear(args.out)
    request = request_from(DemoRequest, args)
    run_demo(request, progress=not args.no_progress)
    print((Path(args.out) / "report" / "report.md").read_text())
    if args.publish is not None:
        from fabrivla_rl.studies.demo.publish import publish_report

        names = publish_report(Path(args.out) / "report", args.publish)
        print(f"published {', '.join(names)} into {args.publish}")
    return 0


def _per_task(args: argparse.Namespace, splits) -> dict:
    return {s: getattr(args, s) for s in splits}


def _jcac_design(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fabrivla_rl.studies.jcac.run import design_heads

    design_heads(
        args.policy,
        args.out,
        args.decisions,
        tasks=args.tasks,
        per_task=_per_task(args, ("scale_fit", "dev")),
        alpha=args.alpha,
        image_size=args.image_size,
        workers=args.workers,
        progress=not args.no_progress,
        condition=args.condition,
    )
    print((Path(args.out) / "head_design.md").read_text())
    return 0


def _jcac_study(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fabrivla_rl.studies.jcac.run import run_study

    run_study(
        args.policy,
        args.out,
        args.decisions,
        per_task=_per_task(args, ("calibration", "test")),
        workers=args.workers,
        design_from=args.design,
        progress=not args.no_progress,
    )
    print((Path(args.out) / "calibration_report.md").read_text())
    return 0


def _study(args: argparse.Namespace) -> int:
    from dataclasses import replace
    from pathlib import Path

    from fabrivla_rl.errors import ConfigurationError
    from fabrivla_rl.studies.declared import STUDY_KINDS, declare, load_study_plan

    if (args.plan or args.plan_arg) is None:
        raise ConfigurationError(
            f"give the study plan: fabrivla-rl study declare PLAN, or study {args.study} --plan PLAN"
        )
    path = args.plan or args.plan_arg
    plan = load_study_plan(path, kind=None if args.study == "declare" else args.study)
    kind = STUDY_KINDS[plan.STUDY]
    if args.workers is not None and hasattr(plan, "workers"):
        plan = replace(plan, workers=args.workers)
    if args.study == "declare":
        if not kind.lockable:
            raise ConfigurationError(
                f"{path}: a '{plan.STUDY}' study has no lock to declare; run it with study {plan.STUDY}"
            )
        declare(plan)
        return 0
    from fabrivla_rl.data.writer_lock import exclusive_writer

    with exclusive_writer(plan.out):  # one writer per study output
        kind.run_function()(plan, progress=not args.no_progress)
    print((Path(plan.out) / kind.report).read_text())
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fabrivla_rl.studies.jcac.calibrate import calibrate_policy

    datasets = {"scale_fit": args.scale_fit, "dev": args.dev, "calibration": args.calibration, "test": args.test}
    report = calibrate_policy(
        args.policy,
        datasets,
        args.out,
        alpha=args.alpha,
        sigma_min=args.sigma_min,
        epochs=args.epochs,
        n_exec=args.n_exec,
        progress=not args.no_progress,
    )
    out = Path(args.out)
    print((out / "calibration_report.md").read_text())
    print(f"wrote {out}/calibration_report.json, .md and .png")
    return 0 if report else 1


#: CollectConfig fields that are not collection options: set by the command from the policy (or its own
#: options of another meaning: --n-exec, --cameras), or left at the library's defaults.
_NOT_COLLECTION_OPTIONS = ("n_exec", "cameras", "policy", "thumbnail_size", "first_k", "video_fps", "concurrent")


def _collection_config(args: argparse.Namespace):
    from fabrivla_rl.collectors.config import CollectConfig

    if args.replan_threshold is not None and not getattr(args, "jcac", None):
        from fabrivla_rl.errors import ConfigurationError

        raise ConfigurationError("--replan-threshold needs JCAC's radius: give the calibration with --jcac")
    return request_from(CollectConfig, args, skip=_NOT_COLLECTION_OPTIONS, concurrent=not args.serial)


def _collect(args: argparse.Namespace) -> int:
    from fabrivla_rl.pipelines.collection import PlanRequest, run_collection

    if args.summary_to is not None:
        _check_summary_file(args.summary_to)
    request = PlanRequest(
        suite=args.suite,
        tasks=args.tasks,
        episodes=args.episodes,
        splits=tuple(args.splits.split(",")),
        conditions=tuple(args.conditions.split(",")),
        first_episode=args.first_episode,
        plan=args.plan,
    )
    summary = run_collection(
        request,
        args.out,
        args.policy,
        _collection_config(args),
        n_exec=args.n_exec,
        noise_std=args.noise_std,
        cameras=_cameras(args.cameras),
        jcac=args.jcac,
        progress=not args.no_progress,
    )
    if summary["ran"]:
        print(
            f"ran {summary['ran']} episodes ({summary['successes']} successes, {summary['decisions']} decisions) "
            f"in {summary['seconds']:.0f} s: {summary['decisions_per_s']:.1f} decisions/s "
            f"({summary['steady_decisions_per_s']:.1f} after start-up)"
        )
    from pathlib import Path

    from fabrivla_rl.data import RunBuffer
    from fabrivla_rl.pipelines.evaluation_report import run_summary_markdown

    table = run_summary_markdown(RunBuffer(args.out))
    markdown = f"## Success per task and condition ({args.policy})\n\n{table}"
    (Path(args.out) / "summary.md").write_text(markdown)
    if args.summary_to is not None:  # a results folder of its own: the table without the buffers beside it
        from fabrivla_rl.data.atomic import atomic_write_bytes

        Path(args.summary_to).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(Path(args.summary_to), markdown.encode())
    print(table)
    print(f"buffers in {args.out} (load with fabrivla_rl.data.RunBuffer); this table in {args.out}/summary.md")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from fabrivla_rl.pipelines.evaluation import evaluate_policy
    from fabrivla_rl.pipelines.evaluation_report import to_markdown

    report = evaluate_policy(
        args.policy,
        args.out,
        _collection_config(args),
        suite=args.suite,
        tasks=args.tasks,
        profile=args.profile,
        episodes=args.episodes,
        split=args.split,
        jcac=args.jcac,
        progress=not args.no_progress,
    )
    print(to_markdown(report, f"{report['suite']} evaluation: {report['policy']}"))
    print(
        f"wrote {args.out}/eval.json, eval.md and eval.png (run buffers in {args.out}/run) in {report['seconds']:.0f} s"
    )
    return 0


def _serve(args: argparse.Namespace) -> int:
    try:
        from fabrivla_rl.serving.launch import build_server, check_bind
        from fabrivla_rl.serving.server import policy_thread, serve
    except ImportError as err:
        from fabrivla_rl.errors import ConfigurationError

        raise ConfigurationError(
            f"serve needs the serve extra ({err.name} is missing): pip install -e '.[serve]'"
        ) from err
    check_bind(args.host, args.port, args.public)
    if args.batch_wait_ms < 0 or args.max_batch < 1:  # checked before the policy loads
        from fabrivla_rl.errors import ConfigurationError

        raise ConfigurationError("--batch-wait-ms must be >= 0 and --max-batch >= 1")
    thread = policy_thread()  # built and queried on one thread (serving/server.py says why)
    server = thread.submit(
        build_server,
        args.policy,
        jcac=args.jcac,
        risk_jcac=args.risk_calibration,
        monitor=args.monitor,
        max_side=args.max_side,
    ).result()

    def ready(port: int) -> None:
        batching = (
            f"batching up to {args.max_batch} within {args.batch_wait_ms:g} ms" if args.batch_wait_ms else "no batching"
        )
        print(f"serving {server.loaded.label} on ws://{args.host}:{port} ({batching}); Ctrl-C stops", flush=True)

    try:
        serve(
            server,
            args.host,
            args.port,
            batch_wait_s=args.batch_wait_ms / 1000,
            max_batch=args.max_batch,
            ready=ready,
            thread=thread,
        )
    except OSError as err:
        from fabrivla_rl.errors import ConfigurationError

        raise ConfigurationError(f"cannot listen on {args.host}:{args.port}: {err.strerror or err}") from err
    return 0


def _migrate(args: argparse.Namespace) -> int:
    from fabrivla_rl.data.migrate import migrate
    from fabrivla_rl.envs import get_suite

    # schema 1 predates suites: every schema-1 directory is Meta-World MT50
    kind = migrate(args.path, "mt50", list(get_suite("mt50").tasks))
    print(f"converted the {kind} {args.path} to storage schema 2 (suite mt50)")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from fabrivla_rl.errors import ConfigurationError, DataError
    from fabrivla_rl.reproduce import Manifest, adopt, check, check_run, dry_run, reproduce

    manifest = Manifest.load(args.manifest)
    if args.check_run:
        if len(args.names) != 1:
            raise ConfigurationError(
                "--check-run compares one entry's output: name that entry (`reproduce demo --check-run runs/demo`)"
            )
        check_run(manifest, args.names[0], args.check_run)
        return 0
    if args.adopt:
        print(f"recorded the digests of {adopt(manifest, args.names or None)} entries in {args.manifest}")
        return 0
    if args.dry_run:
        dry_run(manifest, args.names or None)
        return 0
    if args.check:
        problems = check(manifest, say=lambda line: print(line, file=sys.stderr))
        for line in problems[1:]:
            print(line, file=sys.stderr)
        if problems:
            raise DataError(problems[0] + (f" (and {len(problems) - 1} more above)" if len(problems) > 1 else ""))
        mine = len(manifest.entries) - len(manifest.committed())
        print(
            f"{len(manifest.entries)} manifest entries: every committed output and input digest as recorded "
            f"({mine} under runs/ are your own and not compared; `reproduce NAME --check-run PATH` compares one)"
        )
        return 0
    done = reproduce(manifest, args.names or None, update=args.update, force=args.force)
    print(f"reproduced {len(done)} step(s); everything else was current")
    return 0


def _add_collection_options(p: argparse.ArgumentParser) -> None:
    """The options of :class:`~fabrivla_rl.collectors.config.CollectConfig` a user sets (declared there)."""
    from fabrivla_rl.collectors.config import CollectConfig

    add_options(p, CollectConfig, skip=(*_NOT_COLLECTION_OPTIONS, "render_preset"))
    _add_render_preset(p, policy_default=True)
    p.add_argument(
        "--serial",
        action="store_true",
        help="with --latency-steps: run the D steps after the query instead of during it (same episodes, "
        "for timing comparisons)",
    )
    p.add_argument("--no-progress", action="store_true")


def _add_render_preset(p: argparse.ArgumentParser, policy_default: bool = False) -> None:
    from fabrivla_rl.envs.rendering import DEFAULT_PRESET, RENDER_PRESETS

    default = f"a checkpoint's own preset, else {DEFAULT_PRESET}" if policy_default else DEFAULT_PRESET
    p.add_argument(
        "--render-preset",
        default=None if policy_default else DEFAULT_PRESET,
        choices=list(RENDER_PRESETS),
        help=f"render settings (default: {default}; legacy: the scene's own, as before presets)",
    )


def _add_study_dirs(p: argparse.ArgumentParser) -> None:
    """What both JCAC study stages take: workers, the study directory and the decision directory."""
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", required=True, help="study directory: head_design.json/.md, then the report")
    p.add_argument("--decisions", required=True, help="where the decision tables go (large; not for artifacts/)")
    p.add_argument("--no-progress", action="store_true")


def _add_suite(p: argparse.ArgumentParser, from_checkpoint: bool = False) -> None:
    if from_checkpoint:  # a checkpoint knows its suite
        p.add_argument(
            "--suite",
            default=None,
            help=f"suite name or 'package.module:SUITE' (default: the checkpoint's; {DEFAULT_SUITE} for the expert)",
        )
        return
    p.add_argument(
        "--suite", default=DEFAULT_SUITE, help=f"suite name or 'package.module:SUITE' (default {DEFAULT_SUITE})"
    )


def build_parser() -> argparse.ArgumentParser:
    from fabrivla_rl.studies.declared import STUDY_KINDS

    parser = OneLineParser(prog="fabrivla-rl", description="FabriVLA / JCAC pipeline on TorchRL.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    p = sub.add_parser("tasks", help="list a suite's tasks by group with their instructions")
    _add_suite(p)
    p.set_defaults(run=_tasks)

    from fabrivla_rl.collectors.demo_config import DemoConfig

    p = sub.add_parser("collect-demos", help="collect scripted-expert demonstrations (resumable)")
    _add_suite(p)
    add_options(p, DemoConfig, skip=DEMO_OPTIONS_BY_HAND)
    p.add_argument("--out", required=True, help="dataset directory (created, or resumed)")
    p.add_argument("--cameras", default=None, help=DemoConfig.__dataclass_fields__["cameras"].metadata["help"])
    _add_render_preset(p)
    p.add_argument(
        "--scene",
        action="append",
        default=[],
        metavar="SETTING=V1,V2",
        help="randomise a scene setting over episodes (seed s gets V[s %% n]), e.g. lighting=day,night",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=_collect_demos, request=DemoConfig)

    p = sub.add_parser("params", help="parameter count of a FabriVLA config, by part (built on the meta device)")
    p.add_argument("--config", default="paper", help="paper, small or tiny")
    p.set_defaults(run=_params)

    from fabrivla_rl.pipelines.train_command import TrainCommand

    p = sub.add_parser("train", help="train FabriVLA end to end on a demonstration dataset")
    add_options(p, TrainCommand)
    p.add_argument("--no-progress", action="store_true")
    add_config_file_options(p)
    p.set_defaults(run=_train, request=TrainCommand)

    p = sub.add_parser("calibrate", help="JCAC calibration study (Table 2) on expert-state decisions")
    p.add_argument(
        "--policy",
        required=True,
        help="a trained policy checkpoint directory (frozen), 'expert' or a 'package.module:factory'",
    )
    p.add_argument("--n-exec", type=int, default=None, help="executed horizon H_e (default: the policy's)")
    p.add_argument("--scale-fit", required=True, help="demonstrations of the scale-fit split")
    p.add_argument("--dev", required=True, help="demonstrations of the dev split (early stopping)")
    p.add_argument("--calibration", required=True, help="demonstrations of the calibration split")
    p.add_argument("--test", required=True, help="demonstrations of the test split")
    p.add_argument("--out", required=True)
    p.add_argument("--alpha", type=float, default=0.1, help="target miscoverage (default 0.1)")
    p.add_argument("--sigma-min", type=float, default=1e-3)
    p.add_argument("--epochs", type=int, default=200)
    p.add_argument("--no-progress", action="store_true")
    _add_device(p)
    p.set_defaults(run=_calibrate)

    p = sub.add_parser("jcac-design", help="JCAC at scale, stage 1: scale-fit and dev decisions, frozen head design")
    p.add_argument("--policy", required=True, help="a trained policy checkpoint directory (frozen)")
    p.add_argument("--tasks", default="mt10", help="task names, groups or task sets (default mt10)")
    p.add_argument("--scale-fit", type=int, default=200, help="scale-fit episodes per task (default 200)")
    p.add_argument("--dev", type=int, default=25, help="dev episodes per task (default 25)")
    p.add_argument("--alpha", type=float, default=0.1, help="target miscoverage (default 0.1)")
    p.add_argument("--image-size", type=int, default=112, help="camera frame size (default 112)")
    p.add_argument(
        "--condition",
        default="nominal",
        help="decision-level condition of every expert state (jcac-study keeps it), e.g. the training "
        "lighting mix lighting@day|night (default nominal)",
    )
    _add_study_dirs(p)
    _add_device(p)
    p.set_defaults(run=_jcac_design)

    p = sub.add_parser("jcac-study", help="JCAC at scale, stage 2: calibration and test under the frozen design")
    p.add_argument("--policy", required=True, help="the checkpoint the design was selected on")
    p.add_argument("--calibration", type=int, default=100, help="calibration episodes per task (default 100)")
    p.add_argument("--test", type=int, default=75, help="test episodes per task (default 75)")
    p.add_argument(
        "--design",
        metavar="DIR",
        help="the folder jcac-design wrote the frozen design into, when it is not --out (copied into --out)",
    )
    _add_study_dirs(p)
    _add_device(p)
    p.set_defaults(run=_jcac_study)

    kinds = list(STUDY_KINDS)
    p = sub.add_parser(
        "study",
        help=f"predeclared studies: 'declare PLAN' locks one; {', '.join(kinds)} --plan PLAN runs it",
    )
    p.add_argument("study", choices=["declare", *kinds])
    p.add_argument("plan_arg", nargs="?", default=None, metavar="PLAN", help="the study plan (JSON or YAML)")
    p.add_argument("--plan", default=None, help="the study plan (JSON or YAML)")
    p.add_argument("--workers", type=int, default=None, help="override the plan's worker count (not part of it)")
    p.add_argument("--no-progress", action="store_true")
    _add_device(p)
    p.set_defaults(run=_study)

    p = sub.add_parser("collect", help="closed-loop collection of a run plan into decision/episode buffers")
    _add_suite(p, from_checkpoint=True)
    p.add_argument(
        "--policy",
        default="expert",
        help="'expert' (scripted expert + seeded noise), 'random' (seeded uniform prefixes), a checkpoint "
        "or a 'package.module:factory' returning a LoadedPolicy",
    )
    p.add_argument("--jcac", default=None, help="a JCAC calibration artifact (JSON) to attach after the policy")
    p.add_argument("--tasks", default="easy", help="comma list of tasks and/or tiers (default easy)")
    p.add_argument("--episodes", type=int, default=1, help="episodes per task, split and condition")
    p.add_argument("--splits", default="eval", help="comma list of seed splits (default eval)")
    p.add_argument("--conditions", default="nominal", help="comma list of conditions (default nominal)")
    p.add_argument("--first-episode", type=int, default=0)
    p.add_argument("--plan", default=None, help="an explicit plan.json instead of --tasks/--episodes/...")
    p.add_argument("--cameras", default=None, help="cameras ('' for none; default: the suite's, or the checkpoint's)")
    p.add_argument(
        "--n-exec", type=int, default=None, help="executed horizon H_e (default: the suite's or the checkpoint's)"
    )
    p.add_argument("--noise-std", type=float, default=None, help="noise of the expert policy, per action entry (0.1)")
    p.add_argument("--out", required=True, help="run directory (created, or resumed)")
    p.add_argument(
        "--summary-to",
        default=None,
        metavar="FILE",
        help="also write the success table (OUT/summary.md) to FILE, e.g. into a results folder without the buffers",
    )
    _add_collection_options(p)
    _add_device(p)
    add_config_file_options(p)
    p.set_defaults(run=_collect)

    p = sub.add_parser("eval", help="closed-loop evaluation (per task, per group, group average)")
    _add_suite(p, from_checkpoint=True)
    p.add_argument(
        "--policy",
        default="expert",
        help="'expert' (scripted reference), 'random' (seeded uniform prefixes), a checkpoint directory "
        "or a 'package.module:factory'",
    )
    p.add_argument("--jcac", default=None, help="a JCAC calibration artifact to attach (radii in the buffers)")
    p.add_argument("--tasks", default="all")
    p.add_argument("--profile", default="full", help="full: 10 episodes per task; quick: 1")
    p.add_argument("--episodes", type=int, default=None, help="episodes per task (overrides the profile)")
    p.add_argument("--split", default="eval")
    p.add_argument("--out", required=True, help="report directory; the run buffers go to OUT/run")
    _add_collection_options(p)
    _add_device(p)
    add_config_file_options(p)
    p.set_defaults(run=_eval)

    from fabrivla_rl.pipelines.dagger import DaggerRequest
    from fabrivla_rl.studies.demo.plan import DemoRequest

    p = sub.add_parser(
        "demo",
        help="the main job end to end at small scale: demonstrations, policy, JCAC, closed "
        "loop clean and perturbed, report (resumable)",
    )
    add_options(p, DemoRequest)
    p.add_argument("--fresh", action="store_true", help="delete OUT first instead of resuming")
    p.add_argument(
        "--publish",
        metavar="DIR",
        help="then copy the report, its plots, its compact tables and a review-page screenshot into DIR "
        "(how artifacts/demo is made)",
    )
    p.add_argument("--no-progress", action="store_true")
    _add_device(p)
    add_config_file_options(p)
    p.set_defaults(run=_demo, request=DemoRequest)

    p = sub.add_parser(
        "dagger",
        help="DAgger by simulator cloning: closed-loop rollouts labelled by the expert, "
        "aggregated with the demonstrations, fine-tuned, for K rounds (resumable)",
    )
    add_options(p, DaggerRequest)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(run=_dagger, request=DaggerRequest)

    p = sub.add_parser(
        "steps-curve",
        help="held-out prefix error and raw out-of-range share of a policy by Euler "
        "step count N (does its sampling converge?)",
    )
    p.add_argument("--policy", required=True, help="a FabriVLA checkpoint directory")
    p.add_argument("--heldout", required=True, help="held-out demonstrations of its suite")
    p.add_argument("--steps", default="1,2,5,10,20,50,100", help="comma list of N (default 1,2,5,10,20,50,100)")
    p.add_argument("--out", default=None, help="write the curve as JSON here")
    p.set_defaults(run=_steps_curve)

    p = sub.add_parser(
        "export-policy",
        help="copy a trained checkpoint without optimiser state, weights in bf16 "
        "or fp32, checked on held-out demonstrations",
    )
    p.add_argument("checkpoint", help="a training run's checkpoint directory")
    p.add_argument("out", help="the compact checkpoint directory to write")
    p.add_argument("--dtype", default="bfloat16", choices=["bfloat16", "float32"])
    p.add_argument(
        "--heldout",
        default=None,
        help="held-out demonstrations: refuse the export if the prefix error at the policy's N moves > 2 %%",
    )
    p.set_defaults(run=_export_policy)

    p = sub.add_parser(
        "export-lerobot",
        help="write a demonstration dataset (a frame per control step) or a run buffer (a frame per "
        "decision, with JCAC radii) as a LeRobot v3.0 dataset",
    )
    p.add_argument("src", help="a demonstration dataset (manifest.json) or a run buffer (run.json)")
    p.add_argument("out", help="the LeRobot dataset directory to write (new or empty)")
    p.add_argument(
        "--fps",
        type=int,
        default=None,
        help="frames per second (default: the suite's control rate; for a run buffer divided by H_e)",
    )
    p.add_argument("--repo-id", default=None, help="the Hub name, e.g. me/mt10_demos (for the dataset card)")
    p.set_defaults(run=_export_lerobot)

    p = sub.add_parser(
        "import-lerobot",
        help="read a LeRobot v3.0 dataset (image features) as a demonstration dataset for train, calibrate",
    )
    p.add_argument("src", help="a LeRobot v3.0 dataset directory (meta/info.json, data/)")
    p.add_argument("out", help="the demonstration dataset directory to write (new or empty)")
    p.add_argument("--suite", required=True, help="suite name or 'package.module:SUITE' the data is recorded under")
    p.add_argument(
        "--map",
        action="append",
        default=[],
        metavar="KEY=NAME",
        help="LeRobot feature -> state, action, raw_action, privileged, reward, success, done or a camera "
        "name, e.g. observation.images.front=corner2 (repeatable; LeRobot's usual names need none)",
    )
    p.add_argument(
        "--task",
        action="append",
        default=[],
        metavar="TEXT=TASK",
        help="a LeRobot task string -> the suite task it is (strings that are a task name or instruction need none)",
    )
    p.add_argument("--image-size", type=int, default=None, help="resize frames to N x N (default: keep; square)")
    p.add_argument("--image-stride", type=int, default=None, help="keep a frame every N steps (default: every step)")
    p.add_argument("--episodes", default=None, help="LeRobot episodes to import: START:STOP or a comma list")
    p.add_argument("--split", default="train", help="split name recorded for the episodes (default train)")
    p.set_defaults(run=_import_lerobot)

    p = sub.add_parser("serve", help="serve a policy + JCAC over a websocket in openpi's protocol")
    p.add_argument("--policy", required=True, help="a checkpoint, artifact:NAME or package.module:factory")
    p.add_argument("--jcac", default=None, help="the JCAC calibration artifact of the boxes (radii per query)")
    p.add_argument(
        "--risk-calibration",
        default=None,
        help="an artifact of the same head with per-task references (e.g. an on-policy one) for the comparable risk "
        "(default: --jcac)",
    )
    p.add_argument("--monitor", default=None, help="a context-shift monitor directory (score and flag per query)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default loopback)")
    p.add_argument("--port", type=int, default=8000, help="TCP port (0: any free one; default 8000)")
    p.add_argument("--public", action="store_true", help="allow a non-loopback --host (the server has no auth)")
    p.add_argument(
        "--batch-wait-ms",
        type=float,
        default=0.0,
        help="batch the requests that arrive within this many ms into one policy call (default 0: off)",
    )
    p.add_argument("--max-batch", type=int, default=8, help="largest batch (default 8)")
    p.add_argument("--max-side", type=int, default=1024, help="largest image side a request may send (default 1024)")
    _add_device(p)
    p.set_defaults(run=_serve)

    p = sub.add_parser("reproduce", help="regenerate committed results from the manifest, in dependency order")
    p.add_argument("names", nargs="*", metavar="NAME", help="manifest entries (default: all)")
    p.add_argument("--manifest", default="artifacts/manifest.json", help="the results manifest")
    p.add_argument("--dry-run", action="store_true", help="print the steps and their expected times; run nothing")
    p.add_argument("--check", action="store_true", help="verify every committed output and the digest chain")
    p.add_argument(
        "--check-run",
        metavar="PATH",
        help="compare your own output of the one NAME (e.g. `demo --check-run runs/demo`) with the recorded one",
    )
    p.add_argument("--update", action="store_true", help="record the regenerated digests instead of checking them")
    p.add_argument("--force", action="store_true", help="rerun the named entries even when current")
    p.add_argument("--adopt", action="store_true", help="record the digests of the outputs there now; run nothing")
    p.set_defaults(run=_reproduce)

    p = sub.add_parser("migrate", help="convert a storage-schema-1 run directory or demo dataset in place")
    p.add_argument("path")
    p.set_defaults(run=_migrate)
    return parser


def _add_device(p: argparse.ArgumentParser, more: str = "") -> None:
    p.add_argument(
        "--device",
        default=None,
        help="cpu, cuda or cuda:N for the policy and scale head (default: "
        f"$FABRIVLA_DEVICE, else CUDA when available, else CPU{more})",
    )


class OneLineParser(argparse.ArgumentParser):
    """Option errors in one line (the command, the error, where the usage is), exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (--help for the usage)\n")


def _check_summary_file(path: str) -> None:
    """``--summary-to`` names a file whose folder can be written (before the run starts)."""
    from pathlib import Path

    from fabrivla_rl.errors import ConfigurationError

    if Path(path).is_dir() or not Path(path).name:
        raise ConfigurationError(f"--summary-to {path} is a directory; name the Markdown file to write")
    check_output_dir(Path(path).parent, "--summary-to")


def check_output_dir(path, flag: str = "--out") -> None:
    """Refuse an output directory (given as ``flag``) that cannot be created or written, before anything is."""
    import os
    from pathlib import Path

    from fabrivla_rl.errors import ConfigurationError

    target = Path(path)
    if target.exists() and not target.is_dir():
        raise ConfigurationError(f"{flag} {path} is a file, not a directory")
    ancestor = target
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigurationError(f"{flag} {path} cannot be created: {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ConfigurationError(f"{flag} {path} cannot be written: no write permission in {ancestor}")


def _parse(argv: list[str] | None) -> tuple[argparse.Namespace, argparse.ArgumentParser | None]:
    """Parse ``argv``; a ``--config-file`` becomes the command's defaults first (flags still win)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    command = commands.get(argv[0]) if argv else None
    if command is not None and argv[0] in CONFIG_FILE_COMMANDS:
        early = argparse.ArgumentParser(add_help=False, allow_abbrev=False)  # --config is not --config-file
        early.add_argument("--config-file", default=None)
        path = early.parse_known_args(argv[1:])[0].config_file
        if path:
            apply_config_file(command, path)
    return parser.parse_args(argv), command


def main(argv: list[str] | None = None) -> int:
    try:
        args, command = _parse(argv)
    except FabriVLAError as err:  # a config file that cannot be read or names unknown settings
        print(f"fabrivla-rl {(argv or sys.argv[1:])[0]}: error: {err}", file=sys.stderr)
        return 2
    if getattr(args, "print_config", False):
        print(json.dumps(effective_settings(command, args), indent=2))
        return 0
    try:
        faults.arm()  # the chaos harness's kill points (a no-op unless FABRIVLA_FAULT is set)
        if isinstance(getattr(args, "out", None), str):
            check_output_dir(args.out)
        if getattr(args, "device", None) is not None:
            from fabrivla_rl.policies.device import use_device

            use_device(args.device)  # this process and the workers it starts
        from fabrivla_rl.threads import applied, budget

        with applied(budget("query")):  # a command that trains or starts workers sets its own inside
            return args.run(args)
    except FabriVLAError as err:
        message = str(err)
        if getattr(err, "settings", ()):  # the library names settings; the command writes its flags
            message = flag_message(message, err.settings, getattr(args, "request", None))
        print(f"fabrivla-rl {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fabrivla-rl {args.command}: interrupted; complete episodes are kept, rerun to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
