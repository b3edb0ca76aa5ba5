"""Environment and executor throughput, measured side by side in one run.

(a) per-control-step cost of MetaWorldEnv + ChunkExecutor (and of TorchRL's MultiAction)
    vs the raw gymnasium Meta-World step, all without rendering (goal: <= 1.5x);
(b) one 400-step episode rendering once per decision (H_e=5) vs at every step;
(c) decisions/s with one vs two parallel workers (ParallelEnv), rendering.

Usage: python benchmarks/bench_env.py [--task reach-v3] [--out benchmarks/results/bench_env.json]
"""

from __future__ import annotations

import fabrivla_rl  # noqa: F401  (selects the GL backend before torchrl imports mujoco)

# isort: split
import argparse
import functools
import json
import os
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import MultiAction, TransformedEnv

from fabrivla_rl.envs import make_decision_env, make_parallel_env
from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv


def raw_gym_step_cost(task: str, steps: int, rng: np.random.Generator) -> float:
    import metaworld  # noqa: F401  (registers the Meta-World gymnasium ids)

    env = gym.make("Meta-World/MT1", env_name=task, max_episode_steps=400)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        if term or trunc:
            env.reset()
    dt = time.perf_counter() - t0
    env.close()
    return dt / steps


def decision_env_step_cost(env, n_exec: int, steps: int, rng: np.random.Generator) -> float:
    """Seconds per control step when stepping ``env`` one decision (n_exec steps) at a time."""
    td = env.reset()
    control_steps = 0
    t0 = time.perf_counter()
    while control_steps < steps:
        td["action"] = torch.from_numpy(rng.uniform(-1, 1, (n_exec, 4)).astype(np.float32))
        td = env.step(td)
        nxt = td["next"]
        control_steps += int(nxt.get(("executor", "executed_steps"), torch.tensor(n_exec)))
        td = env.reset() if nxt["done"].any() else nxt
    return (time.perf_counter() - t0) / control_steps


def episode_time(env, n_exec: int, rng: np.random.Generator) -> tuple[float, int]:
    td = env.reset()
    r0 = env.base_env.render_count if hasattr(env, "base_env") else env.render_count
    t0 = time.perf_counter()
    while True:
        shape = (n_exec, 4) if hasattr(env, "base_env") else (4,)
        td["action"] = torch.from_numpy(rng.uniform(-1, 1, shape).astype(np.float32))
        td = env.step(td)["next"]
        if td["done"].any():
            break
    renders = (env.base_env.render_count if hasattr(env, "base_env") else env.render_count) - r0
    return time.perf_counter() - t0, renders


def parallel_rate(task: str, workers: int, decisions: int, n_exec: int, size: int) -> float:
    make = functools.partial(make_decision_env, "mt50", task, n_exec=n_exec, image_size=(size, size))
    env = make() if workers == 1 else make_parallel_env(workers, make)
    td = env.reset()
    shape = (n_exec, 4) if workers == 1 else (workers, n_exec, 4)
    t0 = time.perf_counter()
    done_decisions = 0
    while done_decisions < decisions:
        td["action"] = torch.rand(shape) * 2 - 1
        td, td_next = env.step_and_maybe_reset(td)
        td = td_next
        done_decisions += workers
    rate = done_decisions / (time.perf_counter() - t0)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="reach-v3")
    parser.add_argument("--steps", type=int, default=4000, help="control steps for (a)")
    parser.add_argument("--n-exec", type=int, default=5)
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument("--decisions", type=int, default=80, help="decisions for (c)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds for (a); median reported")
    parser.add_argument("--parts", default="abc", help="which measurements to run (subset of 'abc')")
    parser.add_argument("--out", default="benchmarks/results/bench_env.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    result = {
        "task": args.task,
        "torch_threads": torch.get_num_threads(),
        "osmesa_threads": os.environ.get("LP_NUM_THREADS", "default (one per core)"),
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "n_exec": args.n_exec,
    }
    print(f"threads: torch={result['torch_threads']}  cpus={result['cpu_count']}  task={args.task}  H_e={args.n_exec}")
    rng = np.random.default_rng(0)
    if "a" in args.parts:
        result.update(measure_control_step_cost(args, rng))
    if "b" in args.parts:
        result.update(measure_render_schedule(args, rng))
    if "c" in args.parts:
        result.update(measure_workers(args))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")


def measure_control_step_cost(args, rng) -> dict:
    """(a) no rendering; the three paths interleaved over several rounds, medians reported."""
    ours = make_decision_env("mt50", args.task, n_exec=args.n_exec, cameras=())
    multi = TransformedEnv(MetaWorldEnv(args.task, cameras=()), MultiAction(stack_rewards=False))
    costs = {"raw_gym": [], "executor": [], "multiaction": []}
    for _ in range(args.rounds):
        costs["raw_gym"].append(raw_gym_step_cost(args.task, args.steps, rng))
        costs["executor"].append(decision_env_step_cost(ours, args.n_exec, args.steps, rng))
        costs["multiaction"].append(decision_env_step_cost(multi, args.n_exec, args.steps, rng))
    us = {k: float(np.median(v)) * 1e6 for k, v in costs.items()}
    print("(a) per control step, no rendering (median of interleaved rounds)")
    for k, v in us.items():
        print(f"    {k:12s} {v:8.1f} us   ({v / us['raw_gym']:.2f}x raw)")
    return {
        "a_us_per_control_step": us,
        "a_ratio_executor_vs_raw": us["executor"] / us["raw_gym"],
        "a_ratio_multiaction_vs_raw": us["multiaction"] / us["raw_gym"],
    }


def measure_render_schedule(args, rng) -> dict:
    """(b) one 400-step episode: frames once per decision vs at every control step."""
    size = (args.image_size, args.image_size)
    t_decision, r_decision = episode_time(
        make_decision_env("mt50", args.task, n_exec=args.n_exec, image_size=size), args.n_exec, rng
    )
    t_every, r_every = episode_time(MetaWorldEnv(args.task, image_size=size), args.n_exec, rng)
    print(
        f"(b) 400-step episode, {args.image_size}px: per decision {t_decision:.2f} s ({r_decision} renders),"
        f" every step {t_every:.2f} s ({r_every} renders) -> {t_every / t_decision:.2f}x"
    )
    return {
        "b_episode_s_render_per_decision": t_decision,
        "b_episode_s_render_every_step": t_every,
        "b_renders": {"per_decision": r_decision, "every_step": r_every},
        "b_speedup": t_every / t_decision,
    }


def measure_workers(args) -> dict:
    """(c) decisions/s with one vs two ParallelEnv workers, rendering."""
    rate1 = parallel_rate(args.task, 1, args.decisions, args.n_exec, args.image_size)
    rate2 = parallel_rate(args.task, 2, args.decisions, args.n_exec, args.image_size)
    print(f"(c) decisions/s: 1 worker {rate1:.1f}, 2 workers {rate2:.1f} -> {rate2 / rate1:.2f}x")
    return {"c_decisions_per_s": {"1_worker": rate1, "2_workers": rate2}, "c_speedup_2_vs_1": rate2 / rate1}


if __name__ == "__main__":
    main()
