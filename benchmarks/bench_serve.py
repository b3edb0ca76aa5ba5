"""`fabrivla-rl serve` throughput: 1, 2 and 4 concurrent openpi clients, batching off and on.

Starts the server in a subprocess with a policy + its JCAC set (default: the bundled MT10
reference v3, N = 50, and its expert-state set), sends the same MT50 observation (rendered
once by the suite's env) from C client threads through openpi's own ``WebsocketClientPolicy``
(each its own connection), and reports requests/s and p50/p90 round-trip latency per C, with
the in-process query of the same policy measured side by side in this run (the server's
overhead is the ratio). The server's torch threads and this process's are set and reported.

Usage: python benchmarks/bench_serve.py [--requests 8] [--threads 2] [--batch-wait-ms 20]
       [--out benchmarks/results/bench_serve.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


def observation(task: str, image_size: int, cameras) -> tuple[dict, object]:
    """One request (openpi layout) and the same observation as a TensorDict, from a real env reset."""
    from fabrivla_rl import keys
    from fabrivla_rl.envs.factory import make_control_env

    env = make_control_env("mt50", task, image_size=(image_size, image_size), cameras=cameras)
    td = env.reset(seed=0)
    env.close()
    images = td.get(keys.IMAGE_KEY)
    request = {f"observation/image/{c}": images[c].permute(1, 2, 0).numpy() for c in cameras}
    return {**request, "observation/state": td.get(keys.STATE_KEY).numpy(), "task": task, "noise_seed": 1}, td


def start_server(policy: str, jcac: str, threads: int, *extra: str) -> tuple[subprocess.Popen, str]:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(
        [sys.executable, "-m", "fabrivla_rl.cli", "serve", "--policy", policy, "--jcac", jcac, "--port", "0", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    line = process.stdout.readline()
    if not line.startswith("serving "):
        raise SystemExit(f"the server did not start: {line}{process.stdout.read()}")
    return process, line.split(" on ", 1)[1].split()[0]


def load(uri: str, request: dict, clients: int, per_client: int) -> dict:
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    connections = [WebsocketClientPolicy(uri) for _ in range(clients)]
    for c in connections:  # one warm-up each
        c.infer(request)
    latencies, batches, barrier = [], [], threading.Barrier(clients)
    lock = threading.Lock()

    def run(client):
        barrier.wait()
        for _ in range(per_client):
            t0 = time.perf_counter()
            answer = client.infer(request)
            with lock:
                latencies.append(time.perf_counter() - t0)
                batches.append(answer["server_timing"]["batch_size"])

    threads = [threading.Thread(target=run, args=(c,)) for c in connections]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    lat = np.asarray(latencies) * 1000
    return {
        "clients": clients,
        "requests": len(latencies),
        "requests_per_s": len(latencies) / wall,
        "p50_ms": float(np.percentile(lat, 50)),
        "p90_ms": float(np.percentile(lat, 90)),
        "mean_batch": float(np.mean(batches)),
    }


def in_process(policy: str, jcac: str, td, repeats: int) -> float:
    from fabrivla_rl import keys
    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.policies.loading import load_collection_policy

    module = load_collection_policy(policy, jcac=jcac).module
    query = td.select(keys.IMAGE_KEY, keys.STATE_KEY).clone()
    query.set(keys.INSTRUCTION_KEY, get_suite("mt50").instructions["reach-v3"])
    query.set(keys.NOISE_SEED_KEY, torch.tensor(1))
    module(query.clone())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        module(query.clone())
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1000)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", default="artifact:reference_policy_v3/checkpoint")
    parser.add_argument("--jcac", default="artifacts/jcac_mt10_v3_mw312/calibration_transformer.json")
    parser.add_argument("--requests", type=int, default=8, help="requests per client")
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the server and of this process")
    parser.add_argument("--batch-wait-ms", type=float, default=20.0)
    parser.add_argument("--out", default="benchmarks/results/bench_serve.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    os.environ.setdefault("LP_NUM_THREADS", "1")
    from fabrivla_rl.policies.loading import load_collection_policy

    loaded = load_collection_policy(args.policy)
    request, td = observation("reach-v3", 112, loaded.cameras)
    local_ms = in_process(args.policy, args.jcac, td, repeats=5)
    rows = {}
    for label, extra in (
        ("batching off", ()),
        (f"batching {args.batch_wait_ms:g} ms", ("--batch-wait-ms", str(args.batch_wait_ms))),
    ):
        process, uri = start_server(args.policy, args.jcac, args.threads, *extra)
        try:
            rows[label] = [load(uri, request, c, args.requests) for c in (1, 2, 4)]
        finally:
            process.terminate()
            process.wait(timeout=30)
    result = {
        "policy": args.policy,
        "jcac": args.jcac,
        "in_process_query_ms": local_ms,
        "runs": rows,
        "torch_threads": args.threads,
        "LP_NUM_THREADS": os.environ["LP_NUM_THREADS"],
        "cpus": os.cpu_count(),
        "machine": f"{platform.system()} {platform.machine()}, torch {torch.__version__}",
    }
    print(f"in-process query (median of 5): {local_ms:.0f} ms; server and this process at {args.threads} torch threads")
    print("| server | clients | requests/s | p50 ms | p90 ms | mean batch | p50 / in-process |")
    print("|---|---|---|---|---|---|---|")
    for label, runs in rows.items():
        for r in runs:
            print(
                f"| {label} | {r['clients']} | {r['requests_per_s']:.2f} | {r['p50_ms']:.0f} | {r['p90_ms']:.0f} | "
                f"{r['mean_batch']:.2f} | {r['p50_ms'] / local_ms:.2f} |"
            )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
