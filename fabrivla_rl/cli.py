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
    from pathlib import Path

    from fabrivla_rl.collectors.closed_loop import closed_loop_success
    from fabrivla_rl.collectors.demo_dataset import DemoDataset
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
        rates = closed_loop_success(FabriVLAPolicy(model, tokenizer), trained_tasks, args.eval_episodes,
                                    n_exec=config.n_exec, cameras=config.cameras, image_size=size,
                                    progress=not args.no_progress)  # fmt: skip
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


def _eval(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fabrivla_rl.collectors.closed_loop import run_episodes
    from fabrivla_rl.envs.mt50 import resolve_tasks
    from fabrivla_rl.errors import ConfigurationError
    from fabrivla_rl.studies.mt50_eval import to_markdown, write_report

    profiles = {"quick": 1, "full": 10}
    if args.profile not in profiles:
        raise ConfigurationError(f"unknown profile '{args.profile}'; choose quick or full")
    episodes = args.episodes or profiles[args.profile]
    tasks = resolve_tasks(args.tasks)
    if args.policy == "expert":
        from fabrivla_rl.policies.experts import ScriptedExpert

        def policy_for(task):
            return ScriptedExpert(task, n_exec=1)

        label, n_exec, cameras, per_episode_s = "scripted expert (reactive, H_e=1)", 1, (), 0.15
    else:
        from fabrivla_rl.policies.fabrivla import FabriVLAPolicy, load_policy
        from fabrivla_rl.policies.fabrivla.tokenizer import load_tokenizer

        model = load_policy(args.policy)
        policy = FabriVLAPolicy(model, load_tokenizer(Path(args.policy) / "tokenizer"))

        def policy_for(task):
            return policy

        label, n_exec, cameras = f"FabriVLA {args.policy}", model.config.n_exec, model.config.cameras
        per_episode_s = 400 / n_exec * (0.15 + 0.1 * len(cameras))  # worst case: the full horizon
    print(f"evaluating {len(tasks)} tasks x {episodes} episodes; estimated at most "
          f"{len(tasks) * episodes * per_episode_s / 60:.1f} min", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    outcomes = run_episodes(policy_for, tasks, episodes, n_exec=n_exec, cameras=cameras,
                            image_size=args.image_size, split=args.split, progress=not args.no_progress)  # fmt: skip
    seconds = time.perf_counter() - t0
    extra = {"policy": label, "episodes_per_task": episodes, "n_exec": n_exec, "horizon": 400, "seconds": seconds}
    summary = write_report(outcomes, Path(args.out), label, extra)
    print(to_markdown(summary, f"MT50 evaluation: {label}"))
    print(f"wrote {args.out}/eval.json, eval.md and eval.png in {seconds:.0f} s")
    return 0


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

    p = sub.add_parser("eval", help="MT50 closed-loop evaluation (per task, per tier, tier average)")
    p.add_argument("--policy", default="expert", help="'expert' (scripted reference) or a checkpoint directory")
    p.add_argument("--tasks", default="all")
    p.add_argument("--profile", default="full", help="full: 10 episodes per task; quick: 1")
    p.add_argument("--episodes", type=int, default=None, help="episodes per task (overrides the profile)")
    p.add_argument("--split", default="eval")
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--out", required=True)
    p.add_argument("--no-progress", action="store_true")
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
