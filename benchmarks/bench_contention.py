"""Throughput on a machine that is not quiet: the old thread rule against the thread budget.

A user's machine always runs something else. This measures, on a quiet machine and beside one busy
process (``python -c "while True: pass"``, started before and stopped after each measurement), with
the old thread rule (``FABRIVLA_THREADS=legacy``: the policy process keeps torch's default, one
thread per core) and the thread budget (:mod:`fabrivla_rl.threads`), side by side in one run, each
setting in a fresh process:

- **query**: one policy query of the bundled MT10 reference v3 (N = 50, one 112² frame, no JCAC)
  through ``PolicyServer.infer_batch`` at batch 1 and 2 (median after two warm-ups);
- **closed loop**: ``fabrivla-rl collect`` of that policy with 2 env workers (decisions/s, steady
  state: from the first batch to the last);
- **training**: ``fabrivla-rl train --config small`` on a few MT10 expert demonstrations
  (samples/s, the median of the steps after the first two).

Settings interleave (rule x load, per workload, over ``--rounds`` rounds; medians), so the
machine's own drift between minutes falls on both rules alike. The thread settings of every setting
are recorded beside its figure. Prints one table of ratios and writes JSON.

Usage: python benchmarks/bench_contention.py [--rounds 2] [--repeats 8] [--train-steps 12]
       [--only query,closed-loop,train]
       [--out benchmarks/results/bench_contention.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLICY = "artifact:reference_policy_v3/checkpoint"
TASK = "reach-v3"
RULES = {"legacy": "legacy", "budget": None}  # FABRIVLA_THREADS for each rule (None: unset)
LOADS = ("quiet", "busy")
CLOSED_LOOP = ["--tasks", "reach-v3,button-press-v3", "--episodes", "2", "--workers", "2", "--max-steps", "100"]


def query_ms(batch: int, repeats: int) -> dict:
    """In a fresh process: ms per policy call at ``batch`` (warm-ups dropped), under the rule in force."""
    import importlib

    import fabrivla_rl  # noqa: F401  (first: its OpenMP wait policy precedes torch's import)

    torch = importlib.import_module("torch")

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_serve import observation

    from fabrivla_rl.policies.loading import load_collection_policy
    from fabrivla_rl.serving import PolicyServer
    from fabrivla_rl.threads import applied, budget

    with applied(budget("query")) as threads:
        server = PolicyServer(load_collection_policy(POLICY))
        request, _ = observation(TASK, 112, server.loaded.cameras)
        query = server.spec.query(request)
        times = []
        for i in range(repeats + 2):
            t0 = time.perf_counter()
            server.infer_batch([query] * batch, [TASK] * batch)
            if i >= 2:
                times.append((time.perf_counter() - t0) * 1000)
        return {"ms": statistics.median(times), "all_ms": times, "torch_threads": torch.get_num_threads()} | {
            "threads": threads.record()
        }


def _cli(*argv: str, env: dict) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "fabrivla_rl.cli", *argv], capture_output=True, text=True, env=env, cwd=ROOT
    )
    if done.returncode:
        raise SystemExit(f"fabrivla-rl {argv[0]} failed: {(done.stderr.strip().splitlines() or ['?'])[-1]}")
    return done.stdout


def closed_loop(env: dict, tmp: Path, tag: str) -> dict:
    """decisions/s after start-up (the collector's own steady rate: from its first batch to its last)."""
    import re

    out = tmp / f"closed-loop-{tag}"
    printed = _cli("collect", "--policy", POLICY, *CLOSED_LOOP, "--out", str(out), "--no-progress", env=env)
    steady = re.search(r"\(([\d.]+) after start-up\)", printed)
    from fabrivla_rl.data.run_buffer import RunBuffer

    decisions = RunBuffer(out).decisions_frame()
    return {
        "decisions": len(decisions),
        "decisions_per_s": float(steady.group(1)),
        "policy_ms_median": 1000 * float(decisions["latency_s"].astype(float).median()),
        "threads": json.loads((out / "threads.json").read_text()),
    }


def training(env: dict, demos: Path, tmp: Path, tag: str, steps: int) -> dict:
    out = tmp / f"train-{tag}"
    argv = ["train", "--config", "small", "--data", str(demos), "--steps", str(steps), "--out", str(out)]
    _cli(*argv, "--checkpoint-every", str(10 * steps), "--no-progress", env=env)
    log = out / "logs" / "train" / "scalars" / "samples_per_s.csv"
    rates = [float(row.split(",")[1]) for row in log.read_text().splitlines() if row and row[0].isdigit()]
    record = json.loads((out / "train.json").read_text())
    return {"samples_per_s": statistics.median(rates[2:]), "steps": len(rates), "threads": record["launch"]["threads"]}


def busy() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def run_setting(workload: str, rule: str, load: str, args, tmp: Path, demos: Path | None) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for name in ("FABRIVLA_THREADS", "LP_NUM_THREADS", "OMP_WAIT_POLICY"):  # each child's rule decides
        env.pop(name, None)
    if RULES[rule]:
        env["FABRIVLA_THREADS"] = RULES[rule]
    other = busy() if load == "busy" else None
    try:
        time.sleep(0.5 if other else 0)
        tag = f"{rule}-{load}-{time.monotonic_ns()}"  # a fresh run directory each time (a rerun would resume)
        if workload.startswith("query"):
            batch = workload.split("-b")[1]
            command = [sys.executable, __file__, "--child-query", batch, "--repeats", str(args.repeats)]
            done = subprocess.run(command, capture_output=True, text=True, env=env, cwd=ROOT)
            if done.returncode:
                raise SystemExit(f"{workload} {tag} failed: {done.stderr.strip().splitlines()[-1]}")
            return json.loads(done.stdout.strip().splitlines()[-1])
        if workload == "closed-loop":
            return closed_loop(env, tmp, tag)
        return training(env, demos, tmp, tag, args.train_steps)
    finally:
        if other:
            other.kill()
            other.wait()


METRIC = {
    "query-b1": ("ms", "ms / query"),
    "query-b2": ("ms", "ms / query"),
    "closed-loop": ("decisions_per_s", "decisions/s"),
    "train": ("samples_per_s", "samples/s"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=8, help="timed queries per setting")
    parser.add_argument("--train-steps", type=int, default=12)
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds of every setting (medians)")
    parser.add_argument("--only", default="query,closed-loop,train", help="comma list of workloads")
    parser.add_argument("--out", default="benchmarks/results/bench_contention.json")
    parser.add_argument("--child-query", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child_query:
        print(json.dumps(query_ms(args.child_query, args.repeats)))
        return
    chosen = args.only.split(",")
    workloads = [w for w in ("query-b1", "query-b2", "closed-loop", "train") if w.split("-b")[0] in chosen]
    rows: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        demos = None
        if "train" in workloads:
            demos = tmp / "demos"
            env = {**os.environ, "PYTHONPATH": str(ROOT)}
            _cli(
                "collect-demos",
                "--tasks",
                "reach-v3,button-press-v3",
                "--episodes",
                "2",
                "--image-size",
                "112",
                "--image-stride",
                "2",
                "--out",
                str(demos),
                "--no-progress",
                env=env,
            )
        for round_ in range(args.rounds):
            for workload in workloads:
                for load in LOADS:  # interleaved: legacy, budget, legacy, budget
                    for rule in RULES:
                        result = run_setting(workload, rule, load, args, tmp, demos)
                        rows.setdefault(workload, {}).setdefault(f"{rule}/{load}", []).append(result)
                        key, unit = METRIC[workload]
                        print(
                            f"round {round_ + 1} {workload:12s} {rule:6s} {load:5s} {result[key]:8.1f} {unit}",
                            flush=True,
                        )
    print()
    print(
        f"{os.cpu_count()} CPUs ({len(os.sched_getaffinity(0))} usable); each setting in a fresh process; "
        f"medians of {args.rounds} interleaved round(s)"
    )
    print(
        "| workload | unit | legacy quiet | legacy busy | busy/quiet | budget quiet | budget busy | busy/quiet | budget/legacy quiet |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    summary = {}
    for workload, by in rows.items():
        key, unit = METRIC[workload]
        v = {name: statistics.median(r[key] for r in results) for name, results in by.items()}
        slower = (lambda busy_, quiet: busy_ / quiet) if key == "ms" else (lambda busy_, quiet: quiet / busy_)
        faster = (v["legacy/quiet"] / v["budget/quiet"]) if key == "ms" else (v["budget/quiet"] / v["legacy/quiet"])
        ratios = {
            "legacy_busy_slowdown": slower(v["legacy/busy"], v["legacy/quiet"]),
            "budget_busy_slowdown": slower(v["budget/busy"], v["budget/quiet"]),
            "budget_speedup_quiet": faster,
        }
        summary[workload] = ratios
        print(
            f"| {workload} | {unit} | {v['legacy/quiet']:.1f} | {v['legacy/busy']:.1f} | "
            f"{ratios['legacy_busy_slowdown']:.2f}x | {v['budget/quiet']:.1f} | {v['budget/busy']:.1f} | "
            f"{ratios['budget_busy_slowdown']:.2f}x | {faster:.2f}x |"
        )
    result = {
        "policy": POLICY,
        "rows": rows,
        "rounds": args.rounds,
        "ratios": summary,
        "cpus": os.cpu_count(),
        "usable_cpus": len(os.sched_getaffinity(0)),
        "busy_process": "python -c 'while True: pass'",
        "machine": f"{platform.system()} {platform.machine()}, {platform.processor() or '?'}, python {platform.python_version()}",
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
