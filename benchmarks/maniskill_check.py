"""ManiSkill3 on a GPU machine: build, step a batch of sub-envs, render, collect; steps/s per batch size.

For each batch size N (N = 1: ManiSkill's CPU simulation; N > 1: its GPU simulation),
side by side in one run:

  1. build time of ``ManiSkillEnv(task, num_envs=N)``;
  2. raw ManiSkill steps/s (its own ``step`` with random actions, state only) and the
     suite's (``control_step`` + ``control_output``, the canonical keys, no images): the
     ratio is what the key mapping costs;
  3. one render of the sensor camera for the whole batch (ms) and decisions/s at H_e = 5
     with one render per decision (what the vectorized backend does);
  4. the layout check: a sub-env reset in the last slot gives the layout that slot 0 gets
     from the same seed (the suite's claim that layouts depend on the seed alone);

then a vectorized collection of ``--episodes`` random-policy episodes at the largest N
(episodes, successes, decisions/s). Prints one table naming the device; writes JSON.

Usage:
    PYTHONPATH=. python benchmarks/maniskill_check.py                      # a machine with a Vulkan GPU
    PYTHONPATH=. python benchmarks/maniskill_check.py --suite tests.synthetic_maniskill:SUITE \\
        --batch-sizes 1,4 --steps 20 --episodes 4   # the logic, on the CPU stand-in of ManiSkill's API
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository, when not installed

from fabrivla_rl.collectors import CollectConfig, build_plan, collect  # noqa: E402
from fabrivla_rl.envs import get_suite  # noqa: E402
from fabrivla_rl.envs.suites.maniskill.mapping import to_maniskill_action  # noqa: E402
from fabrivla_rl.policies import RandomChunkPolicy  # noqa: E402

N_EXEC = 5


def device_name() -> str:
    if torch.cuda.is_available():
        return torch.cuda.get_device_name(0)
    return f"CPU ({platform.processor() or platform.machine()})"


def _sync() -> None:
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def _rate(fn, steps: int) -> float:
    """Calls per second of ``fn`` over ``steps`` calls, after two warm-up calls."""
    fn(), fn()
    _sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    _sync()
    return steps / (time.perf_counter() - t0)


def measure(suite, task: str, n: int, steps: int, image_size: int) -> dict:
    t0 = time.perf_counter()
    env = suite.make_vector_env(task, n, image_size=(image_size, image_size))
    build_s = time.perf_counter() - t0
    try:
        sim = env.simulator
        env.reset_slots(range(n), range(n))
        g = torch.Generator().manual_seed(0)
        actions = [torch.rand(n, 7, generator=g) * 2 - 1 for _ in range(8)]
        sim_device = getattr(sim, "device", "cpu")
        raw_actions = [to_maniskill_action(a).to(sim_device) for a in actions]
        i = [0]

        def raw():
            sim.step(raw_actions[i[0] % 8])
            i[0] += 1

        def wrapped():
            env.control_step(actions[i[0] % 8])
            env.control_output(render=False)
            i[0] += 1

        def decision():
            for _ in range(N_EXEC):
                env.control_step(actions[i[0] % 8])
                i[0] += 1
            env.control_output(render=True)

        raw_steps_s = _rate(raw, steps) * n
        env.reset_slots(range(n), range(n))
        wrapped_steps_s = _rate(wrapped, steps) * n
        render_ms = 1000 / _rate(lambda: env.control_output(render=True), max(3, steps // 10))
        env.reset_slots(range(n), range(n))
        decisions_s = _rate(decision, max(3, steps // N_EXEC)) * n
        layout = None
        if n > 1:  # the same seed in slot 0 and in the last slot
            env.reset_slots([0], [123])
            first = env.control_output(render=False)["privileged", "observation"][0].clone()
            env.reset_slots([n - 1], [123])
            last = env.control_output(render=False)["privileged", "observation"][n - 1]
            layout = bool(torch.allclose(first, last, atol=1e-5))
    finally:
        env.close()
    return {
        "num_envs": n,
        "build_s": build_s,
        "raw_steps_s": raw_steps_s,
        "suite_steps_s": wrapped_steps_s,
        "suite_over_raw": wrapped_steps_s / raw_steps_s,
        "render_ms": render_ms,
        "decisions_s": decisions_s,
        "layout_per_slot_reproducible": layout,
    }


def collect_episodes(suite_ref: str, task: str, n: int, episodes: int, image_size: int) -> dict:
    plan = build_plan(suite_ref, [task], episodes)
    with tempfile.TemporaryDirectory() as out:
        config = CollectConfig(image_size=image_size, workers=n, layout="vectorized", thumbnail_size=16)
        summary = collect(plan, Path(out) / "run", RandomChunkPolicy(suite_ref, N_EXEC), config, progress=False)
    return {k: summary[k] for k in ("ran", "successes", "decisions", "seconds", "decisions_per_s")} | {"slots": n}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="maniskill", help="suite reference (default maniskill)")
    p.add_argument("--task", default="PickCube-v1")
    p.add_argument("--batch-sizes", default="1,16,64,256", help="comma list of sub-env counts")
    p.add_argument("--steps", type=int, default=200, help="timed control steps per measurement")
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--episodes", type=int, default=32, help="random-policy episodes collected at the largest batch")
    p.add_argument("--out", default="benchmarks/results/maniskill_check.json")
    args = p.parse_args(argv)
    sizes = [int(s) for s in args.batch_sizes.split(",")]
    suite = get_suite(args.suite)
    rows = [measure(suite, args.task, n, args.steps, args.image_size) for n in sizes]
    collected = collect_episodes(args.suite, args.task, max(sizes), args.episodes, args.image_size)
    try:
        version = metadata.version("mani_skill")
    except metadata.PackageNotFoundError:
        version = None
    report = {
        "device": device_name(),
        "suite": args.suite,
        "task": args.task,
        "image_size": args.image_size,
        "torch_threads": torch.get_num_threads(),
        "mani_skill": version,
        "rows": rows,
        "collect": collected,
    }
    print(f"ManiSkill3 check on {report['device']} ({args.suite}, {args.task}, {args.image_size}px camera)")
    print(
        "| N | build s | raw steps/s | suite steps/s | suite/raw | render ms | decisions/s (H_e=5) | layout by seed |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        layout = (
            "-" if r["layout_per_slot_reproducible"] is None else ("yes" if r["layout_per_slot_reproducible"] else "NO")
        )
        print(
            f"| {r['num_envs']} | {r['build_s']:.1f} | {r['raw_steps_s']:.0f} | {r['suite_steps_s']:.0f} | "
            f"{r['suite_over_raw']:.2f} | {r['render_ms']:.1f} | {r['decisions_s']:.0f} | {layout} |"
        )
    c = collected
    print(
        f"vectorized collection, {c['slots']} slots: {c['ran']} episodes, {c['successes']} successes, "
        f"{c['decisions_per_s']:.0f} decisions/s"
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
