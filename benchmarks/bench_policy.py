"""FabriVLA query cost, measured side by side in one run.

(a) head-only sampling, N=50 Euler steps, with the context's cross-attention K, V cached
    once per query vs recomputed at every step; at the paper's dimensions and context
    length (two 448² views: 2 x (256 + 2) image tokens + a 12-token instruction + the
    state token), and at the small config's; backbone excluded from both sides;
(b) the small config's full per-query latency (preprocessing + backbone + 50 steps) at
    batch 1 and 8;
(c) milliseconds per Euler step, the reference loop over ``FlowHead.velocity`` vs the lean
    ``EulerSampler`` (alternating rounds, medians), small dims at batch 1 and 8, paper dims
    (head only) at batch 1;
(d) the JCAC Transformer head at the paper's dims (565,636 parameters) at batch 1 and 64
    (median, P90), and split-conformal calibration at n = 1,000;
(e) the complete dual-view query on the D1-T scene (§5.5): a trained ``small`` checkpoint +
    its JCAC artifact on frames the env renders (both views), at batch 1: the whole query and
    the JCAC module alone (median, P90), beside the paper's 220.5 ms / 0.481 ms on an RTX 5090.

Usage: python benchmarks/bench_policy.py [--threads 2] [--parts abcde] [--out benchmarks/results/bench_policy.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

import fabrivla_rl  # noqa: F401
from fabrivla_rl.policies.fabrivla import FabriVLA, preset
from fabrivla_rl.policies.fabrivla.backbone import internvl_config, tokens_per_image
from fabrivla_rl.policies.fabrivla.head import FlowHead
from fabrivla_rl.policies.fabrivla.processor import PromptBuilder, preprocess_images, word_tokenizer


def context_length(config, views: int, instruction_tokens: int = 12) -> int:
    return views * (tokens_per_image(internvl_config(config)) + 2) + instruction_tokens


@torch.no_grad()
def head_sampling(config, views: int, steps: int, repeats: int, batch: int = 1) -> dict:
    torch.manual_seed(0)
    width, cfg = config.width, config.head
    head = FlowHead(width, cfg).eval()
    n_ctx = context_length(config, views)
    context = torch.randn(batch, n_ctx, width)
    mask = torch.ones(batch, n_ctx, dtype=torch.bool)
    embodiment = torch.zeros(batch, dtype=torch.long)
    state = torch.zeros(batch, cfg.action_dim)
    noise = torch.rand(batch, cfg.horizon, cfg.action_dim) * 2 - 1

    def run(recompute: bool) -> float:
        t0 = time.perf_counter()
        cache = head.prepare(context, mask, state, embodiment)  # the once-per-query part, on both sides
        x = noise
        for i in range(steps):
            t = torch.full((batch,), i / steps)
            x = x + head.velocity(x, t, cache, embodiment, recompute_kv=recompute) / steps
        return time.perf_counter() - t0

    run(False)  # warm-up
    cached = min(run(False) for _ in range(repeats))
    recomputed = min(run(True) for _ in range(repeats))
    return {
        "batch": batch,
        "context_tokens": n_ctx + 1,
        "width": width,
        "blocks": cfg.blocks,
        "horizon": cfg.horizon,
        "cached_s": cached,
        "recomputed_s": recomputed,
        "speedup": recomputed / cached,
    }


@torch.no_grad()
def small_query_latency(batch: int, repeats: int) -> float:
    config = preset("small")
    torch.manual_seed(0)
    model = FabriVLA(config).eval()
    prompts = PromptBuilder(word_tokenizer(256), model.backbone.tokens_per_image, model.backbone.image_token_id)
    frames = torch.randint(0, 255, (batch, 3, 224, 224), dtype=torch.uint8)
    state = torch.zeros(batch, config.state_dim)
    noise = torch.rand(batch, config.head.horizon, config.head.action_dim) * 2 - 1

    def run() -> float:
        t0 = time.perf_counter()
        pixels = preprocess_images(frames, model.backbone.image_size)
        ids, mask = prompts(["push the puck to the goal"] * batch, views=1)
        model.sample(model.query(pixels, ids, mask, state), noise)
        return time.perf_counter() - t0

    run()
    return min(run() for _ in range(repeats))


def sampler_steps(config, views: int, steps: int, rounds: int, batch: int) -> dict:
    """Milliseconds per Euler step: the reference loop over ``FlowHead.velocity`` vs
    :class:`EulerSampler`, in alternating rounds on the same query (medians)."""
    import statistics

    from fabrivla_rl.policies.fabrivla.sampler import EulerSampler

    torch.manual_seed(0)
    width, cfg = config.width, config.head
    head = FlowHead(width, cfg).eval()
    n_ctx = context_length(config, views)
    embodiment = torch.zeros(batch, dtype=torch.long)
    with torch.no_grad():
        cache = head.prepare(
            torch.randn(batch, n_ctx, width),
            torch.ones(batch, n_ctx, dtype=torch.bool),
            torch.zeros(batch, cfg.action_dim),
            embodiment,
        )
    noise = torch.rand(batch, cfg.horizon, cfg.action_dim) * 2 - 1
    sampler = EulerSampler(head)
    d = config.valid_action_dims

    @torch.no_grad()
    def reference() -> float:
        t0 = time.perf_counter()
        x = noise
        for i in range(steps):
            v = head.velocity(x, torch.full((batch,), i / steps), cache, embodiment)
            v[..., d:] = -noise[..., d:]
            x = x + v / steps
        return (time.perf_counter() - t0) / steps

    def lean() -> float:
        t0 = time.perf_counter()
        sampler.sample(cache, embodiment, noise, steps, d)
        return (time.perf_counter() - t0) / steps

    reference(), lean()  # warm-up
    ref, new = [], []
    for _ in range(rounds):
        ref.append(reference())
        new.append(lean())
    r, n = statistics.median(ref), statistics.median(new)
    return {
        "batch": batch,
        "width": width,
        "blocks": cfg.blocks,
        "reference_ms_per_step": r * 1e3,
        "sampler_ms_per_step": n * 1e3,
        "speedup": r / n,
        "rounds": rounds,
    }


def jcac_latency(batch: int, repeats: int) -> dict:
    """The JCAC Transformer head at the paper's dims (e = 1024, H_e = 5, d = 4, D = 24): per-call
    latency at ``batch`` (median and P90 of ``repeats`` calls)."""
    import numpy as np

    from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig, count_parameters, make_head

    torch.manual_seed(0)
    head = make_head(ScaleHeadConfig(kind="transformer")).eval()
    prefix, context, state = torch.randn(batch, 5, 4), torch.randn(batch, 1024), torch.randn(batch, 24)
    times = []
    with torch.inference_mode():
        for _ in range(20):
            head(prefix, context, state)
        for _ in range(repeats):
            t0 = time.perf_counter()
            head(prefix, context, state)
            times.append(time.perf_counter() - t0)
    return {
        "batch": batch,
        "parameters": count_parameters(head),
        "median_ms": float(np.median(times)) * 1e3,
        "p90_ms": float(np.percentile(times, 90)) * 1e3,
        "calls": repeats,
    }


def calibration_time(n: int, repeats: int = 5) -> float:
    """Seconds to calibrate q̂ from ``n`` decisions (scores from σ of the head, then the conformal rank)."""
    from fabrivla_rl.policies.jcac.conformal import calibrate, joint_scores

    g = torch.Generator().manual_seed(0)
    prefix, reference = torch.randn(n, 5, 4, generator=g), torch.randn(n, 5, 4, generator=g)
    sigma = torch.rand(n, 5, 4, generator=g) + 0.1
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        calibrate(joint_scores(reference, prefix, sigma), 0.1, calibration_ids=range(n))
        best = min(best, time.perf_counter() - t0)
    return best


def d1t_query_latency(policy: str, jcac: str, repeats: int, euler_steps: int | None = None) -> dict:
    """The policy + JCAC query on one rendered D1-T observation, batch 1 (median and P90 of ``repeats``).

    ``euler_steps``: sample with this N instead of the checkpoint's (the paper's 50, for comparison).
    """
    import numpy as np
    from tensordict import TensorDict

    from fabrivla_rl.envs.suites.d1t.env import D1TEnv
    from fabrivla_rl.policies.loading import load_collection_policy

    loaded = load_collection_policy(policy, jcac=jcac)
    vla, jcac_module = loaded.module[0], loaded.module[1]
    if euler_steps is not None:
        vla.model.config.euler_steps = loaded.integration_steps = int(euler_steps)
    env = D1TEnv(image_size=(112, 112), render_preset=loaded.render_preset or "fast")
    obs = env.reset(TensorDict({"episode_seed": 0}))
    obs["policy_query", "noise_seed"] = torch.tensor(0)
    whole, head = [], []
    for i in range(repeats + 3):  # 3 warm-up calls
        td = obs.clone()
        t0 = time.perf_counter()
        td = vla(td)
        t1 = time.perf_counter()
        jcac_module(td)
        t2 = time.perf_counter()
        if i >= 3:
            whole.append(t2 - t0)
            head.append(t2 - t1)
    env.close()
    ms = lambda v, q: float(np.percentile(v, q)) * 1e3  # noqa: E731
    return {
        "policy": policy,
        "jcac": jcac,
        "views": list(loaded.cameras),
        "euler_steps": loaded.integration_steps,
        "median_ms": ms(whole, 50),
        "p90_ms": ms(whole, 90),
        "jcac_median_ms": ms(head, 50),
        "jcac_p90_ms": ms(head, 90),
        "calls": repeats,
        "paper": {"median_ms": 220.5, "p90_ms": 225.7, "jcac_ms": 0.481, "card": "NVIDIA GeForce RTX 5090"},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds of the sampler comparison (c)")
    parser.add_argument("--parts", default="abcde", help="which measurements to run (subset of 'abcde')")
    parser.add_argument("--d1t-policy", default="artifacts/d1t_policy_v2/checkpoint", help="(e): a D1-T checkpoint")
    parser.add_argument(
        "--d1t-jcac", default="artifacts/d1t_policy_v2/jcac/calibration_transformer.json", help="(e): its JCAC artifact"
    )
    parser.add_argument("--out", default="benchmarks/results/bench_policy.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"threads: torch={torch.get_num_threads()}  cpus={os.cpu_count()}  Euler steps N={args.steps}")
    result = {"torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(), "euler_steps": args.steps}
    for name, views, batch in (("paper", 2, 1), ("paper", 2, 8), ("small", 1, 1)) if "a" in args.parts else ():
        r = head_sampling(preset(name), views, args.steps, args.repeats if batch == 1 else 1, batch)
        result[f"head_{name}_batch{batch}"] = r
        print(
            f"(a) head only, {name} dims, batch {batch} (e={r['width']}, L={r['blocks']}, H={r['horizon']}, "
            f"{r['context_tokens']} context tokens): cached K/V {r['cached_s'] * 1e3:.0f} ms, "
            f"recomputed {r['recomputed_s'] * 1e3:.0f} ms -> {r['speedup']:.2f}x"
        )
    for batch in (1, 8) if "b" in args.parts else ():
        s = small_query_latency(batch, args.repeats)
        result[f"small_query_s_batch{batch}"] = s
        print(f"(b) small config, full query at batch {batch}: {s * 1e3:.0f} ms ({s / batch * 1e3:.0f} ms per sample)")
    for name, views, batch in (("small", 1, 1), ("small", 1, 8), ("paper", 2, 1)) if "c" in args.parts else ():
        r = sampler_steps(preset(name), views, args.steps, args.rounds if name == "small" else 2, batch)
        result[f"sampler_{name}_batch{batch}"] = r
        print(
            f"(c) Euler step, {name} dims (head only), batch {batch}: reference {r['reference_ms_per_step']:.2f} ms, "
            f"lean sampler {r['sampler_ms_per_step']:.2f} ms -> {r['speedup']:.2f}x fewer ms per step"
        )
    for batch in (1, 64) if "d" in args.parts else ():
        r = jcac_latency(batch, 500 if batch == 1 else 100)
        result[f"jcac_head_batch{batch}"] = r
        print(
            f"(d) JCAC Transformer head ({r['parameters']:,} parameters), batch {batch}: median {r['median_ms']:.3f} ms, "
            f"P90 {r['p90_ms']:.3f} ms"
        )
    if "d" in args.parts:
        seconds = calibration_time(1000)
        result["jcac_calibration_s_n1000"] = seconds
        print(f"(d) split-conformal calibration at n = 1,000 (scores + exact rank): {seconds * 1e3:.2f} ms")
    if "e" in args.parts and not Path(args.d1t_policy).is_dir():
        print(f"(e) skipped: no D1-T checkpoint at {args.d1t_policy} (see the README's D1-T section)")
    elif "e" in args.parts:
        for key, steps in (("d1t_query_batch1", None), ("d1t_query_batch1_n50", 50)):
            r = d1t_query_latency(args.d1t_policy, args.d1t_jcac, 20 * args.repeats, euler_steps=steps)
            result[key] = r
            print(
                f"(e) D1-T, small policy (N={r['euler_steps']}) + JCAC, two 112² views, batch 1: median "
                f"{r['median_ms']:.1f} ms, P90 {r['p90_ms']:.1f} ms; JCAC module {r['jcac_median_ms']:.3f} ms "
                "(paper, RTX 5090: 220.5 / 225.7 ms, JCAC head 0.481 ms)"
            )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
