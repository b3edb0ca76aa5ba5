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
