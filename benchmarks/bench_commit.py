"""What durable commits cost: one closed-loop episode's commit with and without fsync, side by side.

Collects a few real MT50 episodes (scripted expert + noise) once, then commits their decision
tables again and again through ``RunBuffer.commit`` (the collectors' one commit path) into
fresh run directories on this disk, alternating durable (the files, their directories and the
rename fsync-ed: the default) and not (``atomic.DURABLE = False``, measurement only), and
reports the median milliseconds per episode and the ratio.

Usage: python benchmarks/bench_commit.py [--episodes 20] [--out benchmarks/results/bench_commit.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="commits per mode")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default="benchmarks/results/bench_commit.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from fabrivla_rl.collectors import CollectConfig, RunBuffer, build_plan, collect
    from fabrivla_rl.data import atomic
    from fabrivla_rl.policies import NoisyExpertPolicy

    scratch = Path(tempfile.mkdtemp(prefix="bench_commit_", dir=Path.cwd()))  # this disk, not a tmpfs
    try:
        source = scratch / "source"
        plan = build_plan("mt50", ["reach-v3", "push-v3"], 2)
        config = CollectConfig(image_size=64, max_episode_steps=100)
        collect(plan, source, NoisyExpertPolicy("mt50", 5), config, progress=False)
        run = RunBuffer(source)
        episodes = [(row, run.episode_decisions(row.item).clone()) for row in run.episode_rows()]  # in memory
        per_episode_bytes = sum(p.stat().st_size for p in (source / "episodes").rglob("*") if p.is_file()) / len(
            episodes
        )
        times = {"durable": [], "not durable": []}
        for i in range(args.episodes):
            for mode in times:
                atomic.DURABLE = mode == "durable"
                target = RunBuffer(scratch / f"{mode.replace(' ', '_')}_{i}")
                target.init(run.settings(), run.plan(), run.tasks)
                row, decisions = episodes[i % len(episodes)]
                t0 = time.perf_counter()
                target.commit(row, decisions)
                times[mode].append((time.perf_counter() - t0) * 1000)
        atomic.DURABLE = True
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    medians = {m: statistics.median(v) for m, v in times.items()}
    result = {
        "commits_per_mode": args.episodes,
        "episode_bytes": per_episode_bytes,
        "decisions_per_episode": statistics.mean(len(d) for _, d in episodes),
        "median_ms": medians,
        "p90_ms": {m: sorted(v)[int(0.9 * (len(v) - 1))] for m, v in times.items()},
        "durable_over_not": medians["durable"] / medians["not durable"],
        "torch_threads": args.threads,
        "machine": f"{platform.system()} {platform.machine()}, torch {torch.__version__}",
    }
    print(
        f"commit of one episode ({per_episode_bytes / 1024:.0f} KiB): durable {medians['durable']:.1f} ms, "
        f"without fsync {medians['not durable']:.1f} ms (x{result['durable_over_not']:.2f})"
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
