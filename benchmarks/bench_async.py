"""Closed-loop wall time per episode with a latency budget of d control steps, side by side in one run.

Settings of ``collect`` on the same plan, in alternating rounds: ``d=0`` (synchronous) and,
for each ``d > 0``, ``concurrent`` (the last d actions of a prefix run in a thread while the
next decision is computed) and ``serial`` (the same rule, those steps run after the query).
A serial and a concurrent run of the same d are the same episodes (checked here on the
executed actions); they differ in wall time only. Runs of different d are different
episodes (the chunks are executed from index d), so against ``d=0`` compare per decision
and per control step as well as per episode.

Reported per setting (medians over rounds; the steady rate from the collector's first batch
on, start-up excluded, times decisions per episode): wall s per episode, decisions and control steps
per episode, s per decision, s per control step, the policy query's mean ``latency_s`` and
the rest of a decision (``env_s``: env step, collector, bookkeeping); the ratio concurrent /
serial per d (the median of the per-round ratios: the two runs of a pair are adjacent), and
each setting / d=0. Also the cost of a tail alone (d control steps of the suite env, no
render), which bounds what concurrency can take off a decision.

    python benchmarks/bench_async.py [--suite mt50] [--policy artifact:reference_policy_v3/checkpoint] [--latencies 0,2,4]
        [--tasks reach-v3] [--episodes 2] [--max-steps 60] [--rounds 2] [--workers 1] [--threads 1]
    python benchmarks/bench_async.py --suite d1t --policy artifacts/d1t_policy_v2/checkpoint --tasks cube_to_tray \
        --control-hz 10   # a robot's clock: every control step lasts 100 ms of wall time

``--control-hz HZ`` paces every control step of the suite env to ``1/HZ`` seconds of wall time (the
simulator's own time, then a sleep), as a real arm executes one step per control period: in the
synchronous mode the arm then stands still while a query runs, and the tail of ``d`` steps can
hide up to ``d/HZ`` seconds of it. Without it the simulator runs as fast as it can, and the
tail costs what ``d`` simulator steps cost.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch

import fabrivla_rl  # noqa: F401
from fabrivla_rl.collectors import CollectConfig, RunBuffer, build_plan, collect
from fabrivla_rl.policies.loading import load_collection_policy

DEFAULT_POLICY = "artifact:reference_policy_v3/checkpoint"


def _committed(spec: str) -> bool:
    from fabrivla_rl.artifacts import resolve

    return resolve(spec).is_dir()


def pace_control_steps(suite: str, hz: float) -> None:
    """Make every ``control_step`` of the suite's env class last ``1/hz`` s of wall time (this process)."""
    from fabrivla_rl.envs import get_suite
    from fabrivla_rl.envs.suite import load_reference

    cls = load_reference(get_suite(suite).env, "env")
    step, period = cls.control_step, 1.0 / hz

    def paced(self, action):
        t0 = time.perf_counter()
        out = step(self, action)
        time.sleep(max(0.0, period - (time.perf_counter() - t0)))
        return out

    cls.control_step = paced


def settings(latencies: list[int]) -> list[tuple[str, int, bool]]:
    """``(name, d, concurrent)``: d = 0 once, each d > 0 concurrent and serial."""
    out = []
    for d in latencies:
        out += [("d=0", 0, True)] if d == 0 else [(f"d={d} concurrent", d, True), (f"d={d} serial", d, False)]
    return out


def run(d: int, concurrent: bool, loaded, plan, args) -> dict:
    config = CollectConfig(
        image_size=args.image_size,
        max_episode_steps=args.max_steps,
        workers=args.workers,
        n_exec=loaded.n_exec,
        cameras=tuple(loaded.cameras),
        render_preset=loaded.render_preset,
        latency_steps=d,
        concurrent=concurrent,
    )
    out = Path(tempfile.mkdtemp(prefix="bench_async_"))
    try:
        summary = collect(plan, out / "run", loaded.module, config, policy_factory=loaded.factory, progress=False)
        table = RunBuffer(out / "run").decisions()
        episodes, decisions = summary["ran"], summary["decisions"]
        # steady rate: from the first batch on (envs built, first decision done), as collect reports it
        per_decision = (summary["seconds"] - summary["startup_s"]) / (decisions - 1)
        steps = int(table["executed_steps"].sum())
        query_s = float(table["latency_s"].sum())  # one row per decision (workers=1: one call per row)
        digest = hashlib.sha256(table["executed"].numpy().tobytes() + table["prefix"].numpy().tobytes()).hexdigest()
        return {
            "s_per_episode": per_decision * decisions / episodes,
            "decisions_per_episode": decisions / episodes,
            "steps_per_episode": steps / episodes,
            "s_per_decision": per_decision,
            "ms_per_control_step": 1e3 * per_decision * decisions / steps,
            "query_s": query_s / decisions,
            "env_s": per_decision - query_s / decisions,
            "successes": summary["successes"],
            "digest": digest[:16],
        }
    finally:
        shutil.rmtree(out, ignore_errors=True)


def tail_ms(suite: str, task: str, d: int, repeats: int = 200) -> float:
    """Milliseconds of d control steps of ``task``'s env (state only), averaged: a tail's cost."""
    import numpy as np

    from fabrivla_rl.envs import get_suite
    from fabrivla_rl.envs.deferred import run_actions

    env = get_suite(suite).make_env(task, cameras=())
    env.reset()
    rows = np.zeros((d, env.full_action_spec["action"].shape[-1]), dtype=np.float32)
    total, runs = 0.0, 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, done, _ = run_actions(env, rows)
        total, runs = total + time.perf_counter() - t0, runs + 1
        if done:
            env.reset()
    env.close()
    return 1e3 * total / runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="mt50")
    parser.add_argument(
        "--policy",
        default=DEFAULT_POLICY if _committed(DEFAULT_POLICY) else None,
        help=f"a checkpoint of a chunking policy (default {DEFAULT_POLICY})",
    )
    parser.add_argument("--latencies", default="0,2,4", help="comma list of d (0 is the synchronous baseline)")
    parser.add_argument("--tasks", default="reach-v3", help="comma list of the suite's tasks")
    parser.add_argument("--episodes", type=int, default=2, help="episodes per task per run")
    parser.add_argument("--max-steps", type=int, default=60)
    parser.add_argument("--image-size", type=int, default=112)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of this process")
    parser.add_argument("--render-threads", type=int, default=1, help="LP_NUM_THREADS, if not set already")
    parser.add_argument(
        "--control-hz",
        type=float,
        default=0.0,
        help="pace each control step to 1/HZ s of wall time, as a robot does (default: unpaced)",
    )
    parser.add_argument("--out", default="benchmarks/results/bench_async.json")
    args = parser.parse_args()
    if args.control_hz > 0:
        if args.workers != 1:
            parser.error("--control-hz paces the env class in this process: use --workers 1")
        pace_control_steps(args.suite, args.control_hz)
    if args.policy is None:
        parser.error(f"--policy is required ({DEFAULT_POLICY} does not exist here)")
    torch.set_num_threads(args.threads)
    os.environ.setdefault("LP_NUM_THREADS", str(args.render_threads))
    loaded = load_collection_policy(args.policy, suite=args.suite)
    plan = build_plan(args.suite, args.tasks.split(","), args.episodes, first_episode=300)
    table = settings([int(d) for d in args.latencies.split(",")])
    load_before = os.getloadavg()  # other work on the machine takes the core the tail would use
    results = {name: [] for name, _, _ in table}
    t0 = time.perf_counter()
    for r in range(args.rounds):
        for name, d, concurrent in table if r % 2 == 0 else table[::-1]:
            results[name].append(run(d, concurrent, loaded, plan, args))
            row = results[name][-1]
            print(
                f"round {r + 1} {name:>15}: {row['s_per_episode']:.2f} s/episode, "
                f"{row['s_per_decision'] * 1e3:.1f} ms/decision (query {row['query_s'] * 1e3:.1f}, "
                f"rest {row['env_s'] * 1e3:.1f})",
                flush=True,
            )
    median = {
        name: {k: statistics.median(x[k] for x in rows) for k in rows[0] if k != "digest"}
        for name, rows in results.items()
    }
    base = median["d=0"] if "d=0" in median else None
    ratios = {}
    for name, d, concurrent in table:
        m, entry = median[name], {}
        if d and concurrent:
            pairs = list(zip(results[name], results[f"d={d} serial"]))
            measures = ("s_per_episode", "s_per_decision", "env_s", "query_s")
            entry["concurrent_vs_serial"] = {k: statistics.median(c[k] / s[k] for c, s in pairs) for k in measures}
            entry["tail_ms"] = tail_ms(args.suite, plan[0].task, d)
            entry["tail_share_of_serial_decision"] = entry["tail_ms"] / 1e3 / median[f"d={d} serial"]["s_per_decision"]
            entry["same_episodes_as_serial"] = {x["digest"] for x in results[name]} == {
                x["digest"] for x in results[f"d={d} serial"]
            }
        if base is not None and d:
            entry["vs_d0"] = {k: m[k] / base[k] for k in ("s_per_episode", "s_per_decision", "ms_per_control_step")}
        if entry:
            ratios[name] = entry
    report = {
        "suite": args.suite,
        "policy": args.policy,
        "n_exec": loaded.n_exec,
        "tasks": args.tasks,
        "control_hz": args.control_hz or None,
        "episodes_per_run": len(plan),
        "max_steps": args.max_steps,
        "image_size": args.image_size,
        "rounds": args.rounds,
        "workers": args.workers,
        "torch_threads": torch.get_num_threads(),
        "LP_NUM_THREADS": os.environ["LP_NUM_THREADS"],
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "seconds": time.perf_counter() - t0,
        "settings": median,
        "ratios": ratios,
        "runs": results,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2))
    pacing = f"control steps paced to {args.control_hz:g} Hz, " if args.control_hz else ""
    print(
        f"\nmedians of {args.rounds} rounds; {pacing}{len(plan)} episodes per run, {args.max_steps} steps max, "
        f"{args.workers} worker(s), torch threads {torch.get_num_threads()}, LP_NUM_THREADS "
        f"{os.environ['LP_NUM_THREADS']}, {os.cpu_count()} CPUs, 1-min load {load_before[0]:.1f} before, "
        f"{os.getloadavg()[0]:.1f} after:"
    )
    print(
        f"{'setting':>15} | s/episode | decisions/ep | ms/decision | query ms | rest ms | ms/step | "
        "conc/serial per ep | tail ms | vs d=0 per ep | vs d=0 per step"
    )
    for name, _, _ in table:
        m, ratio = median[name], ratios.get(name, {})
        cs = ratio.get("concurrent_vs_serial", {}).get("s_per_episode")
        same = ratio.get("same_episodes_as_serial")
        v0 = ratio.get("vs_d0", {})
        print(
            f"{name:>15} | {m['s_per_episode']:9.2f} | {m['decisions_per_episode']:12.1f} | "
            f"{m['s_per_decision'] * 1e3:11.1f} | {m['query_s'] * 1e3:8.1f} | {m['env_s'] * 1e3:7.1f} | "
            f"{m['ms_per_control_step']:7.2f} | "
            f"{'' if cs is None else f'{cs:.3f}' + ('' if same else ' (DIFFERENT episodes!)'):>18} | "
            f"{'' if 'tail_ms' not in ratio else format(ratio['tail_ms'], '.2f'):>7} | "
            f"{'' if not v0 else format(v0['s_per_episode'], '.3f'):>13} | "
            f"{'' if not v0 else format(v0['ms_per_control_step'], '.3f'):>15}"
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
