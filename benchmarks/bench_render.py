"""Frame time and pixel difference per render preset, measured side by side in one run.

For each thread count (1 and 2 llvmpipe threads; each in its own process, because llvmpipe
fixes its thread count at a process's first GL context) and image size (112², 224²), one
Meta-World env per preset replays the same layout and actions; at every probe state each
preset renders once, in rotated order, so drift of this machine's speed hits all presets
alike. Reported: median frame time, its ratio to ``legacy``, and the mean / max absolute
pixel difference to ``legacy``'s frame of the same state (0-255).

    python benchmarks/bench_render.py [--task pick-place-v3] [--frames 40] [--out benchmarks/results/bench_render.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import time
from pathlib import Path

import fabrivla_rl  # noqa: F401  (GL backend before mujoco)

#: Presets of the library plus reference points that are not presets (shadows off).
EXTRA = {
    "no-shadows": dict(shadow_size=512, samples=0, buffer="image", shadows=False),
    "1024-noaa-image": dict(shadow_size=1024, samples=0, buffer="image"),
    "2048": dict(shadow_size=2048),
}


def _measure(task: str, size: int, frames: int, threads: int) -> dict:
    os.environ["LP_NUM_THREADS"] = str(threads)
    import numpy as np
    import torch

    from fabrivla_rl.envs.rendering import RENDER_PRESETS, RenderPreset
    from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv

    torch.set_num_threads(1)
    presets = dict(RENDER_PRESETS) | {k: RenderPreset(k, **v) for k, v in EXTRA.items()}
    envs = {}
    for name, preset in presets.items():
        env = MetaWorldEnv(task, cameras=("corner2",), image_size=(size, size))
        env._renderer.close()  # rebuild the renderer with this preset on the same scene
        from fabrivla_rl.envs.rendering import CameraRenderer
        from fabrivla_rl.envs.suites.mt50.env import ROTATE_180

        env._renderer = CameraRenderer(env._sim.model, ("corner2",), size, size, rotate_180=ROTATE_180, preset=preset)
        envs[name] = env
    from tensordict import TensorDict

    for env in envs.values():
        env.reset(TensorDict({"episode_seed": 140_000}))
    rng = np.random.default_rng(0)
    times = {n: [] for n in envs}
    diffs = {n: [] for n in envs}
    maxdiff = {n: 0 for n in envs}
    names = list(envs)
    for k in range(frames):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        for env in envs.values():
            for _ in range(5):
                if env._ep.done:
                    break
                env.control_step(action)
        order = names[k % len(names) :] + names[: k % len(names)]
        shot = {}
        for name in order:
            env = envs[name]
            t0 = time.perf_counter()
            shot[name] = env._renderer.render(env._sim.data)["corner2"]
            times[name].append(time.perf_counter() - t0)
        ref = shot["legacy"].int()
        for name in names:
            d = (shot[name].int() - ref).abs()
            diffs[name].append(float(d.float().mean()))
            maxdiff[name] = max(maxdiff[name], int(d.max()))
    legacy = float(np.median(times["legacy"]))
    out = {}
    for name in names:
        med = float(np.median(times[name]))
        out[name] = {
            "median_ms": 1e3 * med,
            "ratio_to_legacy": med / legacy,
            "mean_abs_diff": float(np.mean(diffs[name])),
            "max_abs_diff": maxdiff[name],
            "library_preset": name in RENDER_PRESETS,
        }
    for env in envs.values():
        env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pick-place-v3")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--sizes", default="112,224")
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--out", default="benchmarks/results/bench_render.json")
    args = parser.parse_args()
    ctx = multiprocessing.get_context("spawn")
    results = {}
    for threads in (int(t) for t in args.threads.split(",")):
        for size in (int(s) for s in args.sizes.split(",")):
            with ctx.Pool(1) as pool:  # a fresh process per thread count and size
                res = pool.apply(_measure, (args.task, size, args.frames, threads))
            results[f"{size}px_{threads}thread"] = res
            print(f"\n{size}x{size}, {threads} llvmpipe thread(s), {args.frames} frames, task {args.task}")
            print(f"  {'preset':18s} {'median ms':>9s} {'x legacy':>8s} {'mean |diff|':>11s} {'max |diff|':>10s}")
            for name, r in res.items():
                star = "" if r["library_preset"] else "  (reference, not a preset)"
                print(
                    f"  {name:18s} {r['median_ms']:9.1f} {r['ratio_to_legacy']:8.2f} {r['mean_abs_diff']:11.3f} "
                    f"{r['max_abs_diff']:10d}{star}"
                )
    meta = {
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "torch_threads": 1,
        "task": args.task,
        "frames": args.frames,
        "camera": "corner2",
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
