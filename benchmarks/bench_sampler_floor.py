"""How far one N = 50 policy query is from its compute floor on this CPU, and what closes the gap.

The floor: the query's FLOPs (torch's flop counter) at the matmul rate this CPU reaches for the
query's own GEMM shapes, run as one chain of GEMMs (every ``addmm`` / ``mm`` / ``bmm`` of one head
step, recorded with their shapes, replayed N times on preallocated tensors; the context's GEMMs
once). Beside it, in the same process and at the same torch thread count:

- ``module``: the policy's whole query (context + N head steps), as collection calls it;
- ``lean``: the head's N steps alone with the lean Euler sampler (context cached);
- ``traced velocity``: the same steps over a ``torch.jit.trace`` of one step (weights as constants);
- ``compiled velocity`` / ``compiled loop``: the same steps with ``torch.compile`` (Inductor's CPU
  backend) of one step's velocity or (``--compile-loop``) of the whole N-step loop, first-call time
  reported apart. Each variant's largest difference from the lean sampler is reported.

Usage: python benchmarks/bench_sampler_floor.py [--threads 1] [--repeats 10] [--no-compile] [--compile-loop]
       [--out benchmarks/results/bench_sampler_floor.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

ROOT = Path(__file__).resolve().parents[1]
POLICY = "artifact:reference_policy_v3/checkpoint"
GEMMS = {"aten.addmm.default", "aten.mm.default", "aten.bmm.default", "aten.baddbmm.default"}


class _RecordGemms(TorchDispatchMode):
    """The GEMM shapes ``(batch, M, K, N)`` of what runs inside it (linear layers, matrix products, the two
    products of each attention call)."""

    def __init__(self):
        super().__init__()
        self.shapes: list[tuple[int, int, int, int]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = str(func)
        if name == "aten.linear.default":  # inference mode dispatches linear whole: (..., K) x (K, N)
            x, weight = args[0], args[1]
            self.shapes.append((1, x.numel() // x.shape[-1], x.shape[-1], weight.shape[0]))
        elif name in GEMMS:
            a, b = (args[1], args[2]) if name in ("aten.addmm.default", "aten.baddbmm.default") else args[:2]
            if a.dim() == 2:
                self.shapes.append((1, a.shape[0], a.shape[1], b.shape[1]))
            else:
                self.shapes.append((a.shape[0], a.shape[1], a.shape[2], b.shape[2]))
        elif "scaled_dot_product" in name:  # two batched products: Q K^T and P V
            q, k = args[0], args[1]
            bh, n, d, m = q.numel() // (q.shape[-2] * q.shape[-1]), q.shape[-2], q.shape[-1], k.shape[-2]
            self.shapes += [(bh, n, d, m), (bh, n, m, d)]
        return func(*args, **(kwargs or {}))


def _chain_ms(shapes, repeats: int) -> float:
    """ms for one pass over ``shapes`` as preallocated GEMMs (the floor's rate at these shapes)."""
    operands = [(torch.randn(b, m, k), torch.randn(b, k, n), torch.empty(b, m, n)) for b, m, k, n in shapes]

    def run():
        for a, b, out in operands:
            torch.bmm(a, b, out=out) if a.shape[0] > 1 else torch.mm(a[0], b[0], out=out[0])

    return _timed(run, repeats, warm=3)


def _traced_sampler(model, sampler, c: dict, steps: int):
    """The N-step loop over a ``torch.jit.trace`` of one step's velocity (weights frozen into the trace:
    no Python between the kernels of a step)."""
    from fabrivla_rl.policies.fabrivla.head import ContextCache, time_embedding
    from fabrivla_rl.policies.fabrivla.sampler import EulerSampler

    model.requires_grad_(False)  # a trace keeps its weights as constants, which must not need gradients
    with torch.no_grad():
        frozen = EulerSampler(model.head)
        head, cache = model.head, c["cache"]
        base = head.position[None] + head.embodiment(c["embodiment"])[:, None, :]
        times = torch.tensor([i / steps for i in range(steps)])
        tembs = time_embedding(times, frozen.width, head.cfg.time_scale)[:, None, None, :]
        mask = cache.mask[:, None, None, :]
        flat = [t for pair in cache.kv for t in pair]

        class Step(torch.nn.Module):
            def forward(self, x, temb, base, mask, *kv):
                pairs = [(kv[i], kv[i + 1]) for i in range(0, len(kv), 2)]
                return frozen.velocity(x, temb, base, ContextCache(kv=pairs, mask=mask, tokens=mask), mask)

        step = torch.jit.trace(Step(), (c["noise"], tembs[0], base, mask, *flat), check_trace=False)
    valid = c["valid_dims"]
    clean, bound = head.cfg.prediction == "clean", head.cfg.clean_bound
    from fabrivla_rl.policies.fabrivla.parameterisation import bounded_clean

    def run():
        with torch.no_grad():
            x, noise = c["noise"], c["noise"]
            for i in range(steps):
                v = step(x, tembs[i], base, mask, *flat)
                if clean:
                    v = (bounded_clean(v, bound) - x) / (1 - i / steps)
                v[..., valid:] = -noise[..., valid:]
                x = x + v / steps
            return x

    return run


def _timed(fn, repeats: int, warm: int = 2) -> float:
    for _ in range(warm):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=50, help="Euler steps N")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--no-compile", action="store_true", help="leave out torch.compile of the velocity")
    parser.add_argument(
        "--compile-loop", action="store_true", help="also torch.compile the whole N-step loop (8 min to compile here)"
    )
    parser.add_argument("--out", default="benchmarks/results/bench_sampler_floor.json")
    args = parser.parse_args()
    from torch.utils.flop_counter import FlopCounterMode

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_serve import observation

    from fabrivla_rl.policies.fabrivla.sampler import EulerSampler
    from fabrivla_rl.policies.loading import load_collection_policy
    from fabrivla_rl.threads import set_torch_threads

    set_torch_threads(args.threads)
    loaded = load_collection_policy(POLICY)
    _, td = observation("reach-v3", 112, loaded.cameras)
    module = loaded.module
    batch = td.unsqueeze(0)
    from fabrivla_rl.policies.fabrivla.model import FabriVLA

    model = next(m for m in module.modules() if isinstance(m, FabriVLA))
    with torch.inference_mode():
        module(batch.clone())  # warm, and the model's own sampler built
    sampler = model.sampler()

    # one query's context cache and inputs, as the policy hands them to the sampler
    cache_inputs = {}
    original = sampler.sample

    def capture(cache, embodiment, noise, steps, valid_dims):
        cache_inputs.update(cache=cache, embodiment=embodiment, noise=noise, steps=steps, valid_dims=valid_dims)
        return original(cache, embodiment, noise, steps, valid_dims)

    sampler.sample = capture
    with torch.inference_mode():
        module(batch.clone())
    sampler.sample = original
    if not cache_inputs:
        raise SystemExit("could not capture the sampler's inputs (the policy did not call EulerSampler.sample)")
    c = cache_inputs
    steps = args.steps

    def lean():
        return sampler.sample(c["cache"], c["embodiment"], c["noise"], steps, c["valid_dims"])

    with FlopCounterMode(display=False) as counter:
        with torch.inference_mode():
            module(batch.clone())
    query_flops = counter.get_total_flops()
    with FlopCounterMode(display=False) as counter:
        lean()
    head_flops = counter.get_total_flops()

    recorder = _RecordGemms()
    with torch.inference_mode(), recorder:
        module(batch.clone())
    query_shapes = recorder.shapes
    recorder = _RecordGemms()
    with torch.inference_mode(), recorder:
        sampler.sample(c["cache"], c["embodiment"], c["noise"], 1, c["valid_dims"])
    step_shapes = recorder.shapes
    chain_step = _chain_ms(step_shapes, args.repeats * 5)
    n_query, n_step = len(query_shapes), len(step_shapes)
    context_shapes = query_shapes[: n_query - steps * n_step] if n_query >= steps * n_step else query_shapes
    chain_context = _chain_ms(context_shapes, args.repeats)
    floor_ms = chain_context + steps * chain_step
    gemm_flops = 2 * sum(b * m * k * n for b, m, k, n in context_shapes) + steps * 2 * sum(
        b * m * k * n for b, m, k, n in step_shapes
    )

    rows = {
        "module": _timed(lambda: module(batch.clone()), args.repeats),
        "lean": _timed(lean, args.repeats),
    }
    compiled = {}
    traced = _traced_sampler(model, sampler, c, steps)
    rows["traced velocity"] = _timed(traced, args.repeats)
    compiled["traced velocity max abs diff"] = float((traced() - lean()).abs().max())
    if not args.no_compile:
        fast = EulerSampler(model.head)
        fast.velocity = torch.compile(fast.velocity, dynamic=False)
        t0 = time.perf_counter()
        fast.sample(c["cache"], c["embodiment"], c["noise"], steps, c["valid_dims"])
        compiled["compiled velocity first call s"] = time.perf_counter() - t0
        rows["compiled velocity"] = _timed(
            lambda: fast.sample(c["cache"], c["embodiment"], c["noise"], steps, c["valid_dims"]), args.repeats
        )
        again = fast.sample(c["cache"], c["embodiment"], c["noise"], steps, c["valid_dims"])
        compiled["compiled velocity max abs diff"] = float((again - lean()).abs().max())
    if args.compile_loop:
        from torch import _dynamo

        _dynamo.reset()
        loop = torch.compile(EulerSampler(model.head).sample.__wrapped__, dynamic=False)
        whole = EulerSampler(model.head)
        t0 = time.perf_counter()
        with torch.inference_mode():
            loop(whole, c["cache"], c["embodiment"], c["noise"], steps, c["valid_dims"])
        compiled["compiled loop first call s"] = time.perf_counter() - t0

        def run_loop():
            with torch.inference_mode():
                return loop(whole, c["cache"], c["embodiment"], c["noise"], steps, c["valid_dims"])

        rows["compiled loop"] = _timed(run_loop, args.repeats)
        ref = lean()
        compiled["compiled loop max abs diff"] = float((run_loop() - ref).abs().max())
    rate = gemm_flops / (floor_ms / 1000) / 1e9
    print(f"torch threads {torch.get_num_threads()}, {os.cpu_count()} CPUs, N = {steps}, batch 1, {POLICY}")
    print(
        f"query FLOPs {query_flops / 1e9:.3f} G (head's N steps {head_flops / 1e9:.3f} G); GEMMs {gemm_flops / 1e9:.3f} G"
    )
    print(
        f"floor: {len(context_shapes)} context GEMMs {chain_context:.1f} ms + {steps} x {n_step} step GEMMs "
        f"{chain_step:.3f} ms = {floor_ms:.1f} ms ({rate:.0f} GFLOP/s at these shapes)"
    )
    print("| variant | ms | / floor |")
    print("|---|---|---|")
    for name, ms in rows.items():
        floor = floor_ms if name == "module" else steps * chain_step
        print(f"| {name} | {ms:.1f} | {ms / floor:.2f} |")
    for k, v in compiled.items():
        print(f"{k}: {v:.3g}")
    result = {
        "policy": POLICY,
        "torch_threads": torch.get_num_threads(),
        "euler_steps": steps,
        "query_flops": query_flops,
        "head_flops": head_flops,
        "gemm_flops": gemm_flops,
        "floor_ms": floor_ms,
        "floor_head_ms": steps * chain_step,
        "gemm_rate_gflops": rate,
        "ms": rows,
        "compiled": compiled,
        "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}",
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
