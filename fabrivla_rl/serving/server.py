"""``fabrivla-rl serve``: a policy + JCAC behind a websocket that openpi's client calls unchanged.

openpi's protocol: on connect the server sends its metadata; each binary frame from the client
is one observation dict, answered by one dict (or, for a request it refuses, a text frame with
the reason, which openpi's client raises as ``RuntimeError``; the connection and the server go
on serving). Everything is packed by :mod:`fabrivla_rl.serving.wire`.

One worker runs the policy, so queries never overlap; with ``batch_wait_s > 0`` the requests that
arrive within that window (at most ``max_batch``) go to the policy as one batch.

Every policy call runs on one thread, the one that loaded the policy where the caller can
arrange it (the CLI builds the server on :func:`policy_thread`): each thread that runs torch's
parallel kernels gets its own OpenMP team, and two teams on this 2-core machine made every
query ~3.5x slower (reference v3 + JCAC: 262-286 ms a query against 75 ms on the loading thread,
``benchmarks/bench_policy_thread.py``; ``asyncio.to_thread`` spread the calls over its pool's threads).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import http
import math
import threading
import time
from dataclasses import dataclass, field

import torch

from fabrivla_rl import keys
from fabrivla_rl.serving import wire
from fabrivla_rl.serving.requests import TASK, RequestError, RequestSpec, split_batch

PROTOCOL = "openpi websocket (msgpack-numpy)"


@dataclass
class PolicyServer:
    """Answers observation dicts with the executed prefix and what JCAC knows about it.

    ``loaded``: a :class:`~fabrivla_rl.policies.loading.LoadedPolicy` (with JCAC attached for radii);
    ``calibration``: the JCAC artifact of its boxes (fingerprint, label); ``risk_calibration``:
    one with per-task references for the comparable risk (default: ``calibration``);
    ``monitor``: a context-shift monitor (score and flag per query); ``calibration_fingerprint``:
    the digest of the calibration artifact and its head (what a study lock records).

    Examples:
        >>> from fabrivla_rl.policies.loading import load_collection_policy
        >>> server = PolicyServer(load_collection_policy("random", suite="tests.toy_suite:SUITE"))
        >>> sorted(server.metadata())[:3]
        ['action_dim', 'calibration', 'calibration_fingerprint']
    """

    loaded: object
    calibration: object | None = None
    risk_calibration: object | None = None
    monitor: object | None = None
    calibration_fingerprint: str | None = None
    max_side: int = 1024
    spec: RequestSpec = field(init=False)

    def __post_init__(self):
        from fabrivla_rl.envs.suite import get_suite

        suite = get_suite(self.loaded.suite)
        self.suite = suite
        self.spec = RequestSpec(
            self.loaded.cameras, suite.embodiment.state_dim, dict(suite.instructions), self.max_side
        )
        self.risk_calibration = self.risk_calibration or self.calibration
        self._lock = threading.Lock()  # one policy call at a time

    def metadata(self) -> dict:
        """What a client receives on connect: the policy, its calibration and the request layout."""
        cal = self.calibration
        return {
            "protocol": PROTOCOL,
            "policy": self.loaded.label,
            "policy_fingerprint": self.loaded.fingerprint,
            "suite": self.loaded.suite,
            "cameras": list(self.loaded.cameras),
            "n_exec": self.loaded.n_exec,
            "action_dim": self.suite.embodiment.action_dim,
            "state_dim": self.suite.embodiment.state_dim,
            "calibration": None if cal is None else cal.label(),
            "calibration_fingerprint": self.calibration_fingerprint,
            "alpha": None if cal is None else float(cal.alpha),
            "risk": None if self.risk_calibration is None else self.risk_calibration.label(),
            "context_monitor": self.monitor is not None,
            "request": self.spec.describe(),
        }

    def run_exclusive(self, queries: list, tasks: list) -> list[dict]:
        """:meth:`infer_batch` under the server's lock (the batching worker takes it too)."""
        with self._lock:
            return self.infer_batch(queries, tasks)

    def infer(self, obs: dict) -> dict:
        """One request's answer (a :class:`RequestError` if the request is malformed)."""
        return self.infer_batch([self.spec.query(obs)], [obs.get(TASK)])[0]

    def infer_batch(self, queries: list, tasks: list) -> list[dict]:
        """Checked queries (:meth:`RequestSpec.query`) in one policy call; one answer each."""
        start = time.perf_counter()
        batch = torch.stack(queries) if len(queries) > 1 else queries[0].unsqueeze(0)
        out = self.loaded.module(batch)
        flags = scores = None
        if self.monitor is not None:
            scores, flags = self.monitor.flag(out.get(keys.POLICY_CONTEXT_KEY).double().numpy())
        ms = (time.perf_counter() - start) * 1000
        answers = []
        for i, task in enumerate(tasks):
            answer = {
                "actions": out.get(keys.ACTION_KEY)[i].numpy(),
                "policy_fingerprint": self.loaded.fingerprint,
                "calibration_fingerprint": self.calibration_fingerprint,
                "server_timing": {"infer_ms": ms, "batch_size": len(queries)},
                # what JCAC and the decision tables read besides the actions (a client may attach its own JCAC)
                "policy_query": {
                    "context": out.get(keys.POLICY_CONTEXT_KEY)[i].float().numpy(),
                    "state": out.get(keys.POLICY_STATE_KEY)[i].float().numpy(),
                },
            }
            if (keys.JCAC_KEY, "radius") in out.keys(include_nested=True):
                sigma = out.get((keys.JCAC_KEY, "sigma"))[i]
                answer["jcac"] = {
                    "sigma": sigma.numpy(),
                    "radius": out.get((keys.JCAC_KEY, "radius"))[i].numpy(),
                    "max_radius": float(out.get((keys.JCAC_KEY, "max_radius"))[i]),
                    "step_max_radius": out.get((keys.JCAC_KEY, "radius"))[i].amax(-1).numpy(),
                }
                answer["risk"] = self._risk(task, float(sigma.max()))
            if self.monitor is not None:
                answer["context_shift"] = {"score": float(scores[i]), "flag": bool(flags[i])}
            answers.append(answer)
        return answers

    def _risk(self, task, max_sigma: float):
        """The task-comparable risk (None without a task or per-task references)."""
        if task is None or self.risk_calibration is None:
            return None
        risk = self.risk_calibration.risk(task, max_sigma)
        return None if math.isnan(risk) else risk


def policy_thread() -> concurrent.futures.ThreadPoolExecutor:
    """The one thread a server's policy is built on and queried from (see the module docstring), with
    the thread budget's torch threads for a query process (OpenMP keeps the count per thread)."""
    from fabrivla_rl.threads import budget, set_torch_threads

    threads = budget("query").policy_threads
    return concurrent.futures.ThreadPoolExecutor(
        max_workers=1, thread_name_prefix="policy", initializer=set_torch_threads, initargs=(threads,)
    )


async def _batches(queue: asyncio.Queue, run_policy, batch_wait_s: float, max_batch: int):
    """The one policy worker: takes a request, waits up to ``batch_wait_s`` for more, answers all
    (``run_policy(queries, tasks)``: the policy call on the policy thread)."""
    loop = asyncio.get_running_loop()
    while True:
        items = [await queue.get()]
        deadline = loop.time() + batch_wait_s
        while batch_wait_s > 0 and len(items) < max_batch:
            timeout = deadline - loop.time()
            if timeout <= 0:
                break
            try:
                items.append(await asyncio.wait_for(queue.get(), timeout))
            except TimeoutError:
                break
        try:
            answers = await run_policy([q for q, _, _ in items], [t for _, t, _ in items])
        except Exception as err:  # noqa: BLE001 - the clients get the reason, the server keeps serving
            for _, _, future in items:
                future.set_exception(err)
            continue
        for (_, _, future), answer in zip(items, answers):
            future.set_result(answer)


async def run_server(
    server: PolicyServer,
    host: str = "127.0.0.1",
    port: int = 8000,
    *,
    batch_wait_s: float = 0.0,
    max_batch: int = 8,
    ready=None,
    stop: asyncio.Event | None = None,
    thread: concurrent.futures.Executor | None = None,
):
    """Serve until ``stop`` is set (or forever); ``ready(port)`` is called once listening.

    ``thread``: the :func:`policy_thread` the server was built on (default: a new one, which
    answers correctly but, for a server built on another thread, at the slower speed the module
    docstring measures).
    """
    import websockets
    from websockets.asyncio.server import serve as ws_serve

    queue: asyncio.Queue = asyncio.Queue()
    metadata = wire.packb(server.metadata())
    own_thread = thread is None
    thread = policy_thread() if own_thread else thread

    async def run_policy(queries: list, tasks: list) -> list[dict]:
        return await asyncio.get_running_loop().run_in_executor(thread, server.run_exclusive, queries, tasks)

    worker = asyncio.create_task(_batches(queue, run_policy, batch_wait_s, max_batch))

    async def handle(connection):
        await connection.send(metadata)
        async for message in connection:
            try:
                if isinstance(message, str):
                    raise RequestError("requests are binary msgpack frames, got text")
                try:
                    obs = wire.unpackb(message)
                except Exception as err:  # noqa: BLE001 - anything msgpack cannot read is a bad request
                    raise RequestError(f"the request is not msgpack-numpy: {err}") from err
                rows = split_batch(obs)
                if rows is None:  # openpi's one observation per frame
                    future = asyncio.get_running_loop().create_future()
                    await queue.put((server.spec.query(obs), obs.get(TASK), future))
                    answer = await future
                else:  # a collector's batch: one policy call, as a local policy makes
                    queries = [server.spec.query(row) for row in rows]
                    tasks = [row.get(TASK) for row in rows]
                    answer = {"batch": await run_policy(queries, tasks)}
            except RequestError as err:
                await connection.send(f"bad request: {err}")
                continue
            except Exception as err:  # noqa: BLE001 - a policy failure is reported, the server goes on
                await connection.send(f"the policy failed on this request: {type(err).__name__}: {err}")
                continue
            try:
                await connection.send(wire.packb(answer))
            except websockets.ConnectionClosed:
                break

    def health(connection, request):
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        return None

    async with ws_serve(handle, host, port, compression=None, max_size=None, process_request=health) as ws:
        if ready is not None:
            ready(ws.sockets[0].getsockname()[1])
        try:
            if stop is None:
                await asyncio.Future()
            else:
                await stop.wait()
        finally:
            worker.cancel()
            if own_thread:
                thread.shutdown(wait=False)


def serve(server: PolicyServer, host: str = "127.0.0.1", port: int = 8000, **kwargs) -> None:
    """Blocking :func:`run_server` (the CLI's ``serve``)."""
    asyncio.run(run_server(server, host, port, **kwargs))
