"""What on-policy references and radius-triggered replanning cost in closed loop, side by side.

Three settings of ``collect`` on the same plan (MT10, one eval episode per task, a capped
horizon), with the reference policy + JCAC of ``docs/``, 2 workers (batched), in
alternating rounds: ``fixed`` (H_e = 5, no references), ``fixed+references`` (every
decision gets the expert's prefix by simulator cloning) and ``replan+references`` (the
study's frozen q75 threshold: a prefix whose max radius exceeds it runs one step).
Reported per setting: median wall seconds per episode, decisions per episode and steady
decisions/s; and the ratios against ``fixed``.

    python benchmarks/bench_cloning.py [--rounds 2] [--max-steps 100] [--out benchmarks/results/bench_cloning.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
from pathlib import Path

import torch

import fabrivla_rl  # noqa: F401
from fabrivla_rl.collectors import CollectConfig, build_plan, collect
from fabrivla_rl.policies.loading import load_collection_policy

POLICY, JCAC = "artifact:reference_policy_v3/checkpoint", "artifacts/jcac_mt10_v3_mw312/calibration_transformer.json"


def run(setting: str, threshold: float, loaded, args) -> dict:
    extra = {
        "fixed": {},
        "fixed+references": {"reference_fraction": 1.0},
        "replan+references": {"reference_fraction": 1.0, "replan_threshold": threshold},
    }[setting]
    config = CollectConfig(
        image_size=112,
        max_episode_steps=args.max_steps,
        workers=args.workers,
        n_exec=loaded.n_exec,
        cameras=tuple(loaded.cameras),
        render_preset=loaded.render_preset,
        **extra,
    )
    out = Path(tempfile.mkdtemp(prefix="bench_cloning_"))
    try:
        plan = build_plan(loaded.suite, "mt10", 1, first_episode=args.first_episode)
        summary = collect(plan, out / "run", loaded.module, config, policy_factory=loaded.factory, progress=False)
        return {
            "s_per_episode": summary["seconds"] / summary["ran"],
            "decisions_per_episode": summary["decisions"] / summary["ran"],
            "steady_decisions_per_s": summary["steady_decisions_per_s"],
        }
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--max-steps", type=int, default=100)
    parser.add_argument("--first-episode", type=int, default=300, help="eval episodes outside every study's")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--thresholds", default="artifacts/closed_loop_mt10_v3_mw312/thresholds.json")
    parser.add_argument("--out", default="benchmarks/results/bench_cloning.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    os.environ.setdefault("LP_NUM_THREADS", "1")
    threshold = json.loads(Path(args.thresholds).read_text())["thresholds"]["0.75"]
    loaded = load_collection_policy(POLICY, jcac=JCAC)
    settings = ("fixed", "fixed+references", "replan+references")
    results = {s: [] for s in settings}
    for r in range(args.rounds):
        for setting in settings if r % 2 == 0 else settings[::-1]:
            results[setting].append(run(setting, threshold, loaded, args))
            print(setting, results[setting][-1], flush=True)
    median = {s: {k: statistics.median(x[k] for x in rows) for k in rows[0]} for s, rows in results.items()}
    base = median["fixed"]
    report = {
        "settings": median,
        "rounds": results,
        "threshold_q75": threshold,
        "torch_threads": args.threads,
        "LP_NUM_THREADS": os.environ["LP_NUM_THREADS"],
        "workers": args.workers,
        "max_steps": args.max_steps,
        "cpu_count": os.cpu_count(),
        "ratios_vs_fixed": {
            s: {
                "s_per_episode": m["s_per_episode"] / base["s_per_episode"],
                "s_per_decision": (m["s_per_episode"] / m["decisions_per_episode"])
                / (base["s_per_episode"] / base["decisions_per_episode"]),
            }
            for s, m in median.items()
        },
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2))
    for s, m in median.items():
        ratio = report["ratios_vs_fixed"][s]
        print(
            f"{s:>18}: {m['s_per_episode']:.2f} s/episode, {m['decisions_per_episode']:.1f} decisions/episode, "
            f"{m['steady_decisions_per_s']:.2f} decisions/s; vs fixed: {ratio['s_per_episode']:.2f}x per episode, "
            f"{ratio['s_per_decision']:.2f}x per decision"
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
