"""FabriVLA query cost, measured side by side in one run.

(a) head-only sampling, N=50 Euler steps, with the context's cross-attention K, V cached
    once per query vs recomputed at every step; at the paper's dimensions and context
    length (two 448² views: 2 x (256 + 2) image tokens + a 12-token instruction + the
    state token), and at the small config's; backbone excluded from both sides;
(b) the small config's full per-query latency (preprocessing + backbone + 50 steps) at
    batch 1 and 8.

Usage: python benchmarks/bench_policy.py [--threads 2] [--out benchmarks/results/bench_policy.json]
"""

from __future__ import annotations

import fabrivla_rl  # noqa: F401

import argparse
import json
import os
import time
from pathlib import Path

import torch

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
    return {"batch": batch, "context_tokens": n_ctx + 1, "width": width, "blocks": cfg.blocks, "horizon": cfg.horizon,
            "cached_s": cached, "recomputed_s": recomputed, "speedup": recomputed / cached}  # fmt: skip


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", default="benchmarks/results/bench_policy.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"threads: torch={torch.get_num_threads()}  cpus={os.cpu_count()}  Euler steps N={args.steps}")
    result = {"torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(), "euler_steps": args.steps}
    for name, views, batch in (("paper", 2, 1), ("paper", 2, 8), ("small", 1, 1)):
        r = head_sampling(preset(name), views, args.steps, args.repeats if batch == 1 else 1, batch)
        result[f"head_{name}_batch{batch}"] = r
        print(f"(a) head only, {name} dims, batch {batch} (e={r['width']}, L={r['blocks']}, H={r['horizon']}, "
              f"{r['context_tokens']} context tokens): cached K/V {r['cached_s'] * 1e3:.0f} ms, "
              f"recomputed {r['recomputed_s'] * 1e3:.0f} ms -> {r['speedup']:.2f}x")  # fmt: skip
    for batch in (1, 8):
        s = small_query_latency(batch, args.repeats)
        result[f"small_query_s_batch{batch}"] = s
        print(f"(b) small config, full query at batch {batch}: {s * 1e3:.0f} ms ({s / batch * 1e3:.0f} ms per sample)")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
