"""Why a policy is queried on the thread that loaded it: one query on that thread vs. on others.

torch's OpenMP kernels give every thread that runs them its own team of workers; once a
second thread has run the policy, both teams compete for the cores. `fabrivla-rl serve` builds
its policy on one dedicated thread and answers every query there (fabrivla_rl/serving/server.py);
this measures the three layouts side by side in one run, in one process each (a team, once made,
stays for the process's life):

- ``one thread``: built and queried on one worker thread (what `serve` does);
- ``loaded on main, queried on a worker``: what `asyncio.to_thread` did before;
- ``queried on main, then on a worker, then on main``: every query after the second thread ran.

Usage: python benchmarks/bench_policy_thread.py [--threads 2] [--repeats 6]
       [--out benchmarks/results/bench_policy_thread.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLICY = "artifact:reference_policy_v3/checkpoint"
JCAC = "artifacts/jcac_mt10_v3_mw312/calibration_transformer.json"
LAYOUTS = {
    "one thread": "one_thread",
    "loaded on main, queried on a worker": "worker_after_main",
    "queried on main, then on a worker, then on main": "main_worker_main",
}


def measure(layout: str, threads: int, repeats: int) -> dict:
    """Runs in a fresh process (``--layout``): milliseconds per query, warm-up dropped."""
    import concurrent.futures
    import time

    import torch

    torch.set_num_threads(threads)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_serve import observation

    from fabrivla_rl.policies.loading import load_collection_policy
    from fabrivla_rl.serving import PolicyServer

    worker = concurrent.futures.ThreadPoolExecutor(max_workers=1)

    def build():
        server = PolicyServer(load_collection_policy(POLICY, jcac=JCAC))
        request, _ = observation("reach-v3", 112, server.loaded.cameras)
        return server, request

    def timed(server, request) -> list[float]:
        times = []
        for _ in range(repeats + 1):
            t0 = time.perf_counter()
            server.infer(request)
            times.append((time.perf_counter() - t0) * 1000)
        return times[1:]

    on_worker = lambda *a: worker.submit(timed, *a).result()  # noqa: E731
    if layout == "one_thread":
        server, request = worker.submit(build).result()
        return {"worker": on_worker(server, request)}
    server, request = build()
    if layout == "worker_after_main":
        return {"worker": on_worker(server, request)}
    return {
        "main before": timed(server, request),
        "worker": on_worker(server, request),
        "main after": timed(server, request),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2, help="torch threads of each process")
    parser.add_argument("--repeats", type=int, default=6)
    parser.add_argument("--out", default="benchmarks/results/bench_policy_thread.json")
    parser.add_argument("--layout", choices=sorted(LAYOUTS.values()), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.layout:  # the child process
        print(json.dumps(measure(args.layout, args.threads, args.repeats)))
        return
    env = {**os.environ, "PYTHONPATH": str(ROOT), "LP_NUM_THREADS": "1"}
    rows = {}
    for label, layout in LAYOUTS.items():
        command = [sys.executable, __file__, "--layout", layout, "--threads", str(args.threads)]
        done = subprocess.run(command + ["--repeats", str(args.repeats)], capture_output=True, text=True, env=env)
        if done.returncode:
            raise SystemExit(f"{layout} failed: {done.stderr.strip().splitlines()[-1]}")
        rows[label] = json.loads(done.stdout.strip().splitlines()[-1])
    median = lambda xs: sorted(xs)[len(xs) // 2]  # noqa: E731
    base = median(rows["one thread"]["worker"])
    print(f"ms per query (median of {args.repeats}), {args.threads} torch threads, {os.cpu_count()} CPUs")
    print("| layout | where | ms | / one thread |")
    print("|---|---|---|---|")
    for label, parts in rows.items():
        for where, times in parts.items():
            print(f"| {label} | {where} | {median(times):.0f} | {median(times) / base:.2f} |")
    result = {
        "policy": POLICY,
        "jcac": JCAC,
        "ms_per_query": rows,
        "torch_threads": args.threads,
        "cpus": os.cpu_count(),
        "machine": f"{platform.system()} {platform.machine()}, python {platform.python_version()}",
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
