"""Closed-loop decisions/s of ``collect``: the settings before the rendering/sampler work vs the new defaults.

"before": the ``legacy`` render preset and the reference Euler loop; "now": the default
preset (``fast``) and the lean sampler; "faithful": the ``faithful`` preset (legacy's images
within 0.1/255) and the lean sampler. Both with the scripted expert + noise (one camera)
and with the ``small`` FabriVLA policy (random weights: the cost is the same), on 1 and 2
workers (batched layout), in alternating rounds on reach-v3. Reported: the median steady
decisions/s (start-up excluded) and the ratio now / before per configuration.

    python benchmarks/bench_closed_loop.py [--rounds 2] [--episodes 2] [--max-steps 60] [--out ...]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import shutil
import statistics
import tempfile
from pathlib import Path

import torch

import fabrivla_rl  # noqa: F401
from fabrivla_rl.collectors import CollectConfig, build_plan, collect
from fabrivla_rl.envs.rendering import DEFAULT_PRESET


def make_policy(name: str, reference_sampler: bool):
    if name == "expert":
        from fabrivla_rl.policies import NoisyExpertPolicy

        return NoisyExpertPolicy("mt50", 5, 0.1)
    from fabrivla_rl.policies.fabrivla import FabriVLA, FabriVLAPolicy, preset
    from fabrivla_rl.policies.fabrivla.processor import word_tokenizer

    torch.manual_seed(0)
    model = FabriVLA(preset(name)).eval()
    model.action_norm.fit(torch.tensor([[-1.0] * 4, [1.0] * 4]))
    model.state_norm.fit(torch.tensor([[-0.5, 0.3, 0.0, -1.0], [0.5, 0.9, 0.3, 1.0]]))
    if reference_sampler:  # the Euler loop as it was: FlowHead.velocity at every step
        model.sample = functools.partial(type(model).sample, model, reference=True)
    return FabriVLAPolicy(model, word_tokenizer(256))


def run(policy_name: str, setting: str, workers: int, args) -> float:
    policy = make_policy(policy_name, reference_sampler=setting == "before")
    preset = {"before": "legacy", "faithful": "faithful", "now": DEFAULT_PRESET}[setting]
    config = CollectConfig(
        image_size=args.image_size, max_episode_steps=args.max_steps, workers=workers, render_preset=preset
    )
    out = Path(tempfile.mkdtemp(prefix="bench_closed_loop_"))
    try:
        plan = build_plan("mt50", ["reach-v3"], args.episodes * workers)
        return collect(plan, out / "run", policy, config, progress=False)["steady_decisions_per_s"]
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=2, help="episodes per worker per run")
    parser.add_argument("--max-steps", type=int, default=60)
    parser.add_argument("--image-size", type=int, default=112)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--policies", default="expert,small")
    parser.add_argument("--out", default="benchmarks/results/bench_closed_loop.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    configs = [(p, w) for p in args.policies.split(",") for w in (1, 2)]
    settings = ("before", "faithful", "now")
    rates = {(p, w, s): [] for p, w in configs for s in settings}
    for r in range(args.rounds):
        for p, w in configs:
            order = settings if r % 2 == 0 else settings[::-1]
            for setting in order:
                rates[p, w, setting].append(run(p, setting, w, args))
                print(
                    f"round {r + 1} {p:6s} {w} worker(s) {setting:6s} {rates[p, w, setting][-1]:6.2f} decisions/s",
                    flush=True,
                )
    result = {
        "torch_threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "default_preset": DEFAULT_PRESET,
        "image_size": args.image_size,
        "max_steps": args.max_steps,
        "rounds": args.rounds,
        "configs": {},
    }
    print(f"\nsteady decisions/s, medians of {args.rounds} rounds (torch threads {args.threads}, {args.image_size}²):")
    for p, w in configs:
        before, faithful, now = (statistics.median(rates[p, w, s]) for s in settings)
        result["configs"][f"{p}_{w}"] = {
            "before": before,
            "faithful": faithful,
            "now": now,
            "ratio": now / before,
            "faithful_ratio": faithful / before,
        }
        print(
            f"  {p:6s} {w} worker(s): before {before:6.2f}  faithful {faithful:6.2f} ({faithful / before:.2f}x)  "
            f"now ({DEFAULT_PRESET}) {now:6.2f} ({now / before:.2f}x)"
        )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
