"""The ``fabrivla-rl`` command.

Errors a user can cause (:class:`~fabrivla_rl.errors.FabriVLAError`) print one line and
exit with status 2; an interrupted run exits with 130 and can be resumed.
"""

from __future__ import annotations

import fabrivla_rl  # noqa: F401  (selects the GL backend before torchrl imports mujoco)

import argparse
import sys
import time

from fabrivla_rl.errors import FabriVLAError


def _tasks(args: argparse.Namespace) -> int:
    from fabrivla_rl.envs.mt50 import INSTRUCTIONS, TIERS

    for tier, tasks in TIERS.items():
        print(f"{tier} ({len(tasks)})")
        for task in tasks:
            print(f"  {task:30s} {INSTRUCTIONS[task]}")
    return 0


def _collect_demos(args: argparse.Namespace) -> int:
    from fabrivla_rl.collectors.demos import DemoConfig, collect_demos
    from fabrivla_rl.collectors.summary import to_markdown

    config = DemoConfig(
        tasks=tuple(args.tasks.split(",")),
        split=args.split,
        episodes=args.episodes,
        first_episode=args.first_episode,
        cameras=tuple(c for c in args.cameras.split(",") if c),
        image_size=args.image_size,
        image_stride=args.image_stride,
        max_episode_steps=args.max_steps,
        keep_failed=args.keep_failed,
        workers=args.workers,
    )
    t0 = time.perf_counter()
    rows = collect_demos(config, args.out, progress=not args.no_progress)
    print(to_markdown(rows, f"Scripted-expert demonstrations ({config.split} split)"))
    print(f"wrote {args.out}/summary.md and summary.json in {time.perf_counter() - t0:.0f} s")
    return 0


def _params(args: argparse.Namespace) -> int:
    import torch

    from fabrivla_rl.policies.fabrivla import FabriVLA, count_parameters, preset

    config = preset(args.config)
    with torch.device("meta"):  # nothing is downloaded or allocated
        model = FabriVLA(config)
    counts = count_parameters(model)
    print(f"FabriVLA '{args.config}' (M={config.kept_layers}, m={config.shallow_layer}, L={config.head.blocks}, "
          f"H={config.head.horizon}, D={config.head.action_dim}, e={config.width})")  # fmt: skip
    for name, n in counts.items():
        print(f"  {name:28s} {n:>14,d}  ({n / 1e6:8.2f} M)")
    return 0


def _train(args: argparse.Namespace) -> int:
    import json
    import shutil
    from pathlib import Path

    from fabrivla_rl.collectors.closed_loop_collector import CollectConfig, collect, success_rates
    from fabrivla_rl.collectors.plan import RunPlan
    from fabrivla_rl.collectors.demo_dataset import DemoDataset
    from fabrivla_rl.collectors.run_buffer import RunBuffer
    from fabrivla_rl.envs.mt50 import TASKS, resolve_tasks
    from fabrivla_rl.policies.fabrivla import FabriVLAPolicy, load_policy, preset
    from fabrivla_rl.policies.fabrivla.data import build_samples
    from fabrivla_rl.policies.fabrivla.evaluation import mean_chunk_baseline_error, policy_prefix_error
    from fabrivla_rl.policies.fabrivla.tokenizer import make_tokenizer
    from fabrivla_rl.policies.fabrivla.train import TrainConfig, train

    config = preset(args.config, backbone_path=args.backbone)
    tokenizer = make_tokenizer(config)
    data = DemoDataset(args.data)
    tasks = resolve_tasks(args.tasks) if args.tasks else None
    samples = build_samples(data, config.head.horizon, config.cameras, config.state_dim, args.action_source, tasks)
    cfg = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, bf16=args.bf16,
                      checkpoint_every=args.checkpoint_every, seed=args.seed, freeze_vision=args.freeze_vision,
                      freeze_text=args.freeze_text, freeze_head=args.freeze_head)  # fmt: skip
    report = train(config, samples, tokenizer, args.out, cfg, resume=args.resume, progress=not args.no_progress)
    print(f"trained {report['step']} steps in {report['seconds']:.0f} s on {report['samples']} samples: "
          f"loss {report['first_loss']:.4f} -> {report['final_loss_mean_last_50']:.4f}")  # fmt: skip
    model = load_policy(Path(args.out) / "checkpoint")
    if args.heldout:
        test = build_samples(DemoDataset(args.heldout), config.head.horizon, config.cameras, config.state_dim,
                             args.action_source, tasks)  # fmt: skip
        report["heldout_prefix_mae_policy"] = policy_prefix_error(model, tokenizer, test)
        report["heldout_prefix_mae_mean_chunk"] = mean_chunk_baseline_error(samples, test, config.n_exec)
        print(f"held-out executed-prefix MAE (env units): policy {report['heldout_prefix_mae_policy']:.4f}, "
              f"per-task mean chunk {report['heldout_prefix_mae_mean_chunk']:.4f}")  # fmt: skip
    if args.eval_episodes:
        trained_tasks = sorted({TASKS[i] for i in samples.task_index.unique().tolist()}, key=TASKS.index)
        size = data.manifest()["settings"]["image_size"]
        run_dir = Path(args.out) / "closed_loop"
        shutil.rmtree(run_dir, ignore_errors=True)  # a new checkpoint: earlier episodes do not count
        collect(RunPlan.build(trained_tasks, args.eval_episodes), run_dir, FabriVLAPolicy(model, tokenizer),
                CollectConfig(n_exec=config.n_exec, cameras=config.cameras, image_size=size,
                              policy=str(Path(args.out) / "checkpoint")),
                progress=not args.no_progress)  # fmt: skip
        rates = success_rates(RunBuffer(run_dir))
        report["closed_loop_success"] = rates
        print("closed-loop success (eval split): " + ", ".join(f"{t} {r:.2f}" for t, r in rates.items()))
    (Path(args.out) / "train.json").write_text(json.dumps(report, indent=2))
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fabrivla_rl.collectors.demo_dataset import DemoDataset
    from fabrivla_rl.policies.fabrivla import FabriVLAPolicy, load_policy
    from fabrivla_rl.policies.fabrivla.tokenizer import load_tokenizer
    from fabrivla_rl.policies.jcac.conformal import exact_alpha
    from fabrivla_rl.policies.jcac.decisions import expert_state_decisions, load_decisions, save_decisions
    from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig
    from fabrivla_rl.studies.calibration import run_calibration_study

    exact_alpha(args.alpha)
    out = Path(args.out)
    model = load_policy(args.policy)
    policy = FabriVLAPolicy(model, load_tokenizer(Path(args.policy) / "tokenizer"))
    cfg = model.config
    tables = {}
    for split, root in (("scale_fit", args.scale_fit), ("dev", args.dev), ("calibration", args.calibration),
                        ("test", args.test)):  # fmt: skip
        cache = out / "decisions" / split
        if (cache / "decisions.json").exists():
            tables[split] = load_decisions(cache)[0]
        else:
            tables[split] = expert_state_decisions(policy, DemoDataset(root), cfg.n_exec, progress=not args.no_progress)
            save_decisions(tables[split], cache, split, cfg.n_exec, str(args.policy))
    base = ScaleHeadConfig(context_dim=cfg.width, state_dim=cfg.head.action_dim, n_exec=cfg.n_exec,
                           action_dim=cfg.valid_action_dims, sigma_min=args.sigma_min)  # fmt: skip
    report = run_calibration_study(tables, args.alpha, out, base, epochs=args.epochs, progress=not args.no_progress)
    print((out / "calibration_report.md").read_text())
    print(f"wrote {out}/calibration_report.json, .md and .png")
    return 0 if report else 1


def _collection_config(args: argparse.Namespace, loaded, cameras) -> "CollectConfig":  # noqa: F821
    from fabrivla_rl.collectors.closed_loop_collector import CollectConfig

    return CollectConfig(n_exec=loaded.n_exec, cameras=tuple(cameras), image_size=args.image_size,
                         max_episode_steps=args.max_steps, policy=loaded.label, workers=args.workers,
                         layout=args.layout, backend=args.backend, ray_address=args.ray_address,
                         video=args.video)  # fmt: skip


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def _run_plan(plan, out, loaded, config, args) -> dict:
    from fabrivla_rl.collectors.closed_loop_collector import collect, estimate_seconds

    print(f"{len(plan)} episodes ({loaded.label}); {config.workers} worker(s), {config.backend} backend; "
          f"estimated at most {_duration(estimate_seconds(len(plan), config, loaded.per_query_s))}",
          flush=True)  # fmt: skip
    remote_workers = config.backend == "ray" or (config.workers > 1 and config.layout == "per-env")
    if remote_workers and loaded.factory is not None:
        summary = collect(plan, out, None, config, policy_factory=loaded.factory, progress=not args.no_progress)
    else:
        summary = collect(plan, out, loaded.module, config, progress=not args.no_progress)
    if summary["already_done"]:
        print(f"resumed: {summary['already_done']} of {summary['planned']} episodes were already on disk")
    return summary


def _collect(args: argparse.Namespace) -> int:
    from fabrivla_rl.collectors.plan import RunPlan
    from fabrivla_rl.envs.mt50 import resolve_tasks
    from fabrivla_rl.policies.loading import load_collection_policy

    cameras = tuple(c for c in args.cameras.split(",") if c)
    loaded = load_collection_policy(args.policy, n_exec=args.n_exec, noise_std=args.noise_std, cameras=cameras,
                                    jcac=args.jcac)  # fmt: skip
    if args.plan:
        plan = RunPlan.load(args.plan)
    else:
        plan = RunPlan.build(resolve_tasks(args.tasks), args.episodes, splits=args.splits.split(","),
                             conditions=args.conditions.split(","), first_episode=args.first_episode)  # fmt: skip
    config = _collection_config(args, loaded, loaded.cameras)
    summary = _run_plan(plan, args.out, loaded, config, args)
    if summary["ran"]:
        print(f"ran {summary['ran']} episodes ({summary['successes']} successes, {summary['decisions']} decisions) "
              f"in {summary['seconds']:.0f} s: {summary['decisions_per_s']:.1f} decisions/s")  # fmt: skip
    print(f"buffers in {args.out} (load with fabrivla_rl.collectors.RunBuffer)")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fabrivla_rl.collectors.plan import RunPlan
    from fabrivla_rl.collectors.run_buffer import RunBuffer
    from fabrivla_rl.envs.mt50 import resolve_tasks
    from fabrivla_rl.errors import ConfigurationError
    from fabrivla_rl.policies.loading import load_collection_policy
    from fabrivla_rl.studies.mt50_eval import report_from_run, to_markdown

    profiles = {"quick": 1, "full": 10}
    if args.profile not in profiles:
        raise ConfigurationError(f"unknown profile '{args.profile}'; choose quick or full")
    episodes = args.episodes or profiles[args.profile]
    tasks = resolve_tasks(args.tasks)
    if args.policy == "expert":  # the reference upper bound: reactive, noiseless, state only
        loaded = load_collection_policy("expert", n_exec=1, noise_std=0.0)
        loaded.label = "scripted expert (reactive, H_e=1)"
        cameras = ()
    else:
        loaded = load_collection_policy(args.policy, jcac=args.jcac)
        cameras = loaded.cameras
    plan = RunPlan.build(tasks, episodes, splits=[args.split])
    config = _collection_config(args, loaded, cameras)
    out = Path(args.out)
    summary = _run_plan(plan, out / "run", loaded, config, args)
    extra = {"policy": loaded.label, "episodes_per_task": episodes, "n_exec": loaded.n_exec,
             "integration_steps": 50 if args.policy != "expert" else None, "horizon": args.max_steps,
             "split": args.split, "seconds": summary["seconds"], "workers": config.workers}  # fmt: skip
    report = report_from_run(RunBuffer(out / "run"), out, loaded.label, extra)
    print(to_markdown(report, f"MT50 evaluation: {loaded.label}"))
    print(f"wrote {out}/eval.json, eval.md and eval.png (run buffers in {out}/run) in {summary['seconds']:.0f} s")
    return 0


def _add_collection_options(p: argparse.ArgumentParser, workers: int) -> None:
    p.add_argument("--workers", type=int, default=workers, help=f"parallel env workers (default {workers})")
    p.add_argument("--layout", default="batched", choices=["batched", "per-env"],
                   help="batched: one policy call per step over all workers; per-env: a policy copy per worker")
    p.add_argument("--backend", default="local", choices=["local", "ray"])
    p.add_argument("--ray-address", default=None, help="address of an existing Ray cluster (default: start one)")
    p.add_argument("--image-size", type=int, default=112, help="camera frame size (default 112)")
    p.add_argument("--max-steps", type=int, default=400, help="episode horizon in control steps (default 400)")
    p.add_argument("--video", action="store_true", help="write one video per episode under OUT/videos")
    p.add_argument("--no-progress", action="store_true")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fabrivla-rl", description="FabriVLA / JCAC pipeline on TorchRL.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("tasks", help="list the MT50 tasks by tier with their instructions")
    p.set_defaults(run=_tasks)

    p = sub.add_parser("collect-demos", help="collect scripted-expert demonstrations (resumable)")
    p.add_argument("--tasks", required=True, help="comma list of task names and/or tiers (easy, hard, all)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per task (default 10)")
    p.add_argument("--split", default="train", help="seed split: train, dev, scale-fit, calibration, test, eval")
    p.add_argument("--first-episode", type=int, default=0, help="index of the first episode in the split")
    p.add_argument("--out", required=True, help="dataset directory (created, or resumed)")
    p.add_argument("--workers", type=int, default=2, help="parallel worker processes (0/1: in-process)")
    p.add_argument("--cameras", default="corner2", help="comma list of cameras ('' for none)")
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--image-stride", type=int, default=5, help="store a frame every N control steps")
    p.add_argument("--max-steps", type=int, default=400, help="episode horizon in control steps")
    p.add_argument("--keep-failed", action="store_true", help="also keep episodes where the expert failed")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=_collect_demos)

    p = sub.add_parser("params", help="parameter count of a FabriVLA config, by part (built on the meta device)")
    p.add_argument("--config", default="paper", help="paper, small or tiny")
    p.set_defaults(run=_params)

    p = sub.add_parser("train", help="train FabriVLA end to end on a demonstration dataset")
    p.add_argument("--config", default="small", help="paper, small or tiny")
    p.add_argument("--data", required=True, help="demonstration dataset (fabrivla-rl collect-demos)")
    p.add_argument("--out", required=True, help="run directory: checkpoint/, loss.png, train.json")
    p.add_argument("--tasks", default=None, help="restrict to these tasks (default: all in the dataset)")
    p.add_argument("--backbone", default=None, help="local InternVL checkpoint directory (paper config)")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--bf16", action="store_true", help="bf16 autocast")
    p.add_argument("--checkpoint-every", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--action-source", default="executed", choices=["executed", "raw"])
    p.add_argument("--freeze-vision", action="store_true")
    p.add_argument("--freeze-text", action="store_true")
    p.add_argument("--freeze-head", action="store_true")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint")
    p.add_argument("--heldout", default=None, help="held-out demonstrations: report executed-prefix error")
    p.add_argument("--eval-episodes", type=int, default=0, help="closed-loop episodes per trained task")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(run=_train)

    p = sub.add_parser("calibrate", help="JCAC calibration study (Table 2) on expert-state decisions")
    p.add_argument("--policy", required=True, help="a trained policy checkpoint directory (frozen)")
    p.add_argument("--scale-fit", required=True, help="demonstrations of the scale-fit split")
    p.add_argument("--dev", required=True, help="demonstrations of the dev split (early stopping)")
    p.add_argument("--calibration", required=True, help="demonstrations of the calibration split")
    p.add_argument("--test", required=True, help="demonstrations of the test split")
    p.add_argument("--out", required=True)
    p.add_argument("--alpha", type=float, default=0.1, help="target miscoverage (default 0.1)")
    p.add_argument("--sigma-min", type=float, default=1e-3)
    p.add_argument("--epochs", type=int, default=200)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(run=_calibrate)

    p = sub.add_parser("collect", help="closed-loop collection of a run plan into decision/episode buffers")
    p.add_argument("--policy", default="expert", help="'expert' (scripted expert + seeded noise) or a checkpoint")
    p.add_argument("--jcac", default=None, help="a JCAC calibration artifact (JSON) to attach after the policy")
    p.add_argument("--tasks", default="easy", help="comma list of tasks and/or tiers (default easy)")
    p.add_argument("--episodes", type=int, default=1, help="episodes per task, split and condition")
    p.add_argument("--splits", default="eval", help="comma list of seed splits (default eval)")
    p.add_argument("--conditions", default="nominal", help="comma list of conditions (default nominal)")
    p.add_argument("--first-episode", type=int, default=0)
    p.add_argument("--plan", default=None, help="an explicit plan.json instead of --tasks/--episodes/...")
    p.add_argument("--cameras", default="corner2", help="cameras of the expert policy ('' for none)")
    p.add_argument("--n-exec", type=int, default=5, help="executed horizon H_e of the expert policy")
    p.add_argument("--noise-std", type=float, default=0.1, help="noise of the expert policy, per action entry")
    p.add_argument("--out", required=True, help="run directory (created, or resumed)")
    _add_collection_options(p, workers=2)
    p.set_defaults(run=_collect)

    p = sub.add_parser("eval", help="MT50 closed-loop evaluation (per task, per tier, tier average)")
    p.add_argument("--policy", default="expert", help="'expert' (scripted reference) or a checkpoint directory")
    p.add_argument("--jcac", default=None, help="a JCAC calibration artifact to attach (radii in the buffers)")
    p.add_argument("--tasks", default="all")
    p.add_argument("--profile", default="full", help="full: 10 episodes per task; quick: 1")
    p.add_argument("--episodes", type=int, default=None, help="episodes per task (overrides the profile)")
    p.add_argument("--split", default="eval")
    p.add_argument("--out", required=True, help="report directory; the run buffers go to OUT/run")
    _add_collection_options(p, workers=2)
    p.set_defaults(run=_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except FabriVLAError as err:
        print(f"fabrivla-rl {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fabrivla-rl {args.command}: interrupted; complete episodes are kept, rerun to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
