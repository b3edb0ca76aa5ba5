"""One-command check of a GPU machine: the paper-size FabriVLA query, the head, JCAC and DDP training.

Runs with torch, transformers (and their own dependencies: safetensors, tokenizers, tqdm,
numpy) and this repository on ``PYTHONPATH`` — no torchrl, tensordict or mujoco, which the
GPU machines lack. All weights are random (bf16 on a GPU); nothing is downloaded.

  1. one dual-view query of ``--config`` (default ``paper``) at batch 1: preprocessing of two
     views, backbone, fusion, N = 50 Euler steps (median, P90 over repeats; the paper:
     220.5 ms median on an RTX 5090);
  2. head only, N = 50, cross-attention K/V cached once per query vs recomputed per step;
  3. the JCAC Transformer scale head at batch 1 (the paper: 0.481 ms);
  4. a few DDP training steps of ``--ddp-config`` (default ``small``) on synthetic frames with
     one process per visible GPU (NCCL), or two CPU processes (gloo) without a GPU.

Prints one table naming the device and writes JSON.

Usage:
    PYTHONPATH=. python benchmarks/gpu_check.py                        # on a GPU machine
    python benchmarks/gpu_check.py --config tiny --ddp-config tiny --repeats 3 --ddp-steps 2   # CPU smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository, when not installed

from fabrivla_rl.policies.device import autocast, bf16_supported, resolve_device  # noqa: E402
from fabrivla_rl.policies.fabrivla.config import preset  # noqa: E402
from fabrivla_rl.policies.fabrivla.model import FabriVLA  # noqa: E402
from fabrivla_rl.policies.fabrivla.processor import preprocess_images  # noqa: E402
from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig, make_head  # noqa: E402

PAPER = {"query_median_ms": 220.5, "query_p90_ms": 225.7, "jcac_head_ms": 0.481, "card": "NVIDIA GeForce RTX 5090"}
INSTRUCTION = "place the cube on the tray"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time(fn, device, repeats: int, warmup: int = 2) -> dict:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        _sync(device)
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append((time.perf_counter() - t0) * 1000)
    times.sort()
    return {
        "median_ms": statistics.median(times),
        "p90_ms": times[min(len(times) - 1, int(0.9 * len(times)))],
        "repeats": repeats,
    }


def _prompt_ids(model: FabriVLA, views: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """Input ids of a dual-view prompt without a tokenizer: image tokens where the backbone expects them."""
    image = [1] + [model.backbone.image_token_id] * model.backbone.tokens_per_image + [2]
    text = [5 + (hash(w) % 200) for w in INSTRUCTION.split()]
    ids = torch.tensor([image * views + text], device=device)
    return ids, torch.ones_like(ids)


def query_checks(config_name: str, device: torch.device, repeats: int, bf16: bool) -> dict:
    config = preset(config_name)
    config.tokenizer = "word"  # random weights: no checkpoint tokenizer is needed for timing
    torch.manual_seed(0)
    model = FabriVLA(config).to(device).eval()
    views = 2
    size = model.backbone.image_size
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (views, 3, size, size), generator=g, dtype=torch.uint8).to(device)
    ids, mask = _prompt_ids(model, views, device)
    state = torch.zeros(1, config.state_dim, device=device)
    noise = (torch.rand(1, config.head.horizon, config.head.action_dim, generator=g) * 2 - 1).to(device)

    def full_query():
        with torch.inference_mode(), autocast(device, bf16):
            q = model.query(preprocess_images(frames, size), ids, mask, state)
            return model.sample(q, noise, steps=50)

    with torch.inference_mode(), autocast(device, bf16):
        q = model.query(preprocess_images(frames, size), ids, mask, state)
    out = {
        "config": config_name,
        "parameters": sum(p.numel() for p in model.parameters()),
        "context_tokens": int(ids.shape[1]) + 1,
        "query": _time(full_query, device, repeats),
    }

    def head(recompute: bool):
        def run():
            with torch.inference_mode(), autocast(device, bf16):
                model.sample(q, noise, steps=50, recompute_kv=recompute)

        return run

    out["head_cached_kv"] = _time(head(False), device, repeats)
    out["head_recomputed_kv"] = _time(head(True), device, repeats)
    jcac_cfg = ScaleHeadConfig(
        kind="transformer",
        context_dim=config.width,
        state_dim=config.head.action_dim,
        n_exec=config.n_exec,
        action_dim=config.valid_action_dims,
    )
    jcac = make_head(jcac_cfg).to(device).eval()
    prefix = torch.zeros(1, config.n_exec, config.valid_action_dims, device=device)
    ctx, st = torch.zeros(1, config.width, device=device), torch.zeros(1, config.head.action_dim, device=device)

    def jcac_query():
        with torch.inference_mode():
            jcac(prefix, ctx, st)

    out["jcac_head"] = _time(jcac_query, device, max(repeats, 20) * 5)
    out["jcac_parameters"] = sum(p.numel() for p in jcac.parameters())
    if device.type == "cuda":
        out["peak_memory_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
        torch.cuda.empty_cache()
    return out


def _synthetic_samples(config, n: int = 64):
    from fabrivla_rl.policies.fabrivla.data import ChunkSamples

    g = torch.Generator().manual_seed(1)
    size = int(config.backbone["vision_config"]["image_size"][0])
    h, d = config.head.horizon, config.valid_action_dims
    return ChunkSamples(
        frames=torch.randint(0, 256, (n, 2, 3, size, size), generator=g, dtype=torch.uint8),
        state=torch.rand(n, config.state_dim, generator=g),
        actions=torch.rand(n, h, d, generator=g),
        action_is_pad=torch.zeros(n, h, dtype=torch.bool),
        task_index=torch.zeros(n, dtype=torch.long),
        episode_seed=torch.arange(n),
        tasks=("cube_to_tray",),
        task_instructions=(INSTRUCTION,),
    )


def _ddp_worker(
    rank: int,
    world: int,
    port: int,
    config_name: str,
    steps: int,
    batch: int,
    device: str,
    bf16: bool,
    out: str,
    data_workers: int,
) -> None:
    from fabrivla_rl.policies.fabrivla.processor import word_tokenizer
    from fabrivla_rl.policies.fabrivla.train import Launch, TrainConfig, train

    os.environ.update(
        RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port)
    )
    torch.set_num_threads(1 if device == "cpu" else torch.get_num_threads())
    config = preset(config_name)
    config.cameras = ("third_person", "wrist")
    report = train(
        config,
        _synthetic_samples(config),
        word_tokenizer(256, [INSTRUCTION]),
        out,
        TrainConfig(steps=steps, batch_size=batch, lr=1e-4, bf16=bf16, checkpoint_every=10**9, warmup_steps=1),
        progress=False,
        launch=Launch(device=device, data_workers=data_workers),
    )
    if rank == 0:
        Path(out, "ddp.json").write_text(json.dumps(report))


def ddp_check(config_name: str, device: torch.device, steps: int, batch: int, bf16: bool, data_workers: int) -> dict:
    world = torch.cuda.device_count() if device.type == "cuda" else 2
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        torch.multiprocessing.spawn(
            _ddp_worker,
            nprocs=world,
            join=True,
            args=(world, port, config_name, steps, batch, device.type, bf16, tmp, data_workers),
        )
        report = json.loads(Path(tmp, "ddp.json").read_text())
    seconds = report["seconds"]
    return {
        "config": config_name,
        "processes": world,
        "backend": "nccl" if device.type == "cuda" else "gloo",
        "global_batch": batch,
        "steps": steps,
        "data_workers": data_workers,
        "seconds_per_step": seconds / steps,
        "samples_per_second": batch * steps / seconds,
        "first_loss": report["first_loss"],
    }


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)} ({torch.cuda.device_count()} visible)"
    return f"CPU {platform.processor() or platform.machine()} ({torch.get_num_threads()} torch threads)"


def table(result: dict) -> str:
    q, d = result["query_checks"], result.get("ddp")
    rows = [
        ("device", result["device"]),
        ("torch / transformers", f"{result['torch']} / {result['transformers']}"),
        (
            f"query, {q['config']} ({q['parameters'] / 1e6:.1f} M params, {q['context_tokens']} context tokens), batch 1",
            f"median {q['query']['median_ms']:.1f} ms, P90 {q['query']['p90_ms']:.1f} ms "
            f"(paper {PAPER['query_median_ms']} / {PAPER['query_p90_ms']} ms, {PAPER['card']})",
        ),
        ("head only, N=50, K/V cached", f"median {q['head_cached_kv']['median_ms']:.1f} ms"),
        (
            "head only, N=50, K/V recomputed",
            f"median {q['head_recomputed_kv']['median_ms']:.1f} ms "
            f"({q['head_recomputed_kv']['median_ms'] / q['head_cached_kv']['median_ms']:.2f}x)",
        ),
        (
            f"JCAC head ({q['jcac_parameters']:,} params), batch 1",
            f"median {q['jcac_head']['median_ms']:.3f} ms, P90 {q['jcac_head']['p90_ms']:.3f} ms (paper {PAPER['jcac_head_ms']} ms)",
        ),
    ]
    if "peak_memory_gib" in q:
        rows.append(("peak GPU memory (query checks)", f"{q['peak_memory_gib']:.2f} GiB"))
    if d:
        rows.append(
            (
                f"DDP training, {d['config']}, {d['processes']} x {d['backend']}, global batch {d['global_batch']}, "
                f"{d['data_workers']} data workers",
                f"{d['seconds_per_step'] * 1000:.0f} ms/step, {d['samples_per_second']:.1f} samples/s",
            )
        )
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="paper", help="the config of the query checks (paper, small, tiny)")
    p.add_argument("--ddp-config", default="small", help="the config of the DDP training steps")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--ddp-steps", type=int, default=5)
    p.add_argument("--ddp-batch", type=int, default=8, help="global batch of the DDP steps")
    p.add_argument("--no-ddp", action="store_true")
    p.add_argument(
        "--data-workers",
        type=int,
        default=None,
        help="DataLoader workers per DDP process (default: 2 on a GPU, 0 on a CPU); run with 0 and 2 to see "
        "whether batch preparation keeps the GPU fed",
    )
    p.add_argument("--device", default=None, help="default: CUDA when available, else CPU")
    p.add_argument("--threads", type=int, default=None, help="torch threads (CPU)")
    p.add_argument("--out", default="benchmarks/results/gpu_check.json")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    bf16 = device.type == "cuda" and bf16_supported(device)  # the paper's precision on a GPU; fp32 on a CPU
    import transformers

    result = {
        "device": device_name(device),
        "device_type": device.type,
        "bf16": bf16,
        "torch": torch.__version__,
        "transformers": transformers.__version__,
        "python": platform.python_version(),
        "paper": PAPER,
        "query_checks": query_checks(args.config, device, args.repeats, bf16),
    }
    if not args.no_ddp:
        workers = args.data_workers if args.data_workers is not None else (2 if device.type == "cuda" else 0)
        result["ddp"] = ddp_check(args.ddp_config, device, args.ddp_steps, args.ddp_batch, bf16, workers)
    print(table(result))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
