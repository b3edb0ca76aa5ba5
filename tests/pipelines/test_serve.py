"""`fabrivla-rl serve` against openpi's own client: the wire bytes, a query bit-equal to an
in-process one, refused requests that leave the server serving, and batching."""

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from fabrivla_rl import keys
from fabrivla_rl.policies.loading import policy_from_label
from fabrivla_rl.serving import PolicyServer, RequestError, wire
from tests.toy_suite import REFERENCE, TASKS

openpi = pytest.importorskip("openpi_client.websocket_client_policy", reason="openpi-client (scripts/setup.sh)")
from openpi_client import msgpack_numpy  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
# openpi's client connects the way websockets >= 14 deprecates (not a context manager)
pytestmark = pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager:DeprecationWarning")


def test_the_wire_bytes_are_openpis():
    message = {
        "actions": np.arange(12, dtype=np.float32).reshape(3, 4),
        "flags": np.array([True, False]),
        "nested": {"risk": np.float64(0.25), "n": np.int64(3), "none": None, "text": "reach"},
    }
    assert wire.packb(message) == msgpack_numpy.packb(message)
    back = wire.unpackb(msgpack_numpy.packb(message))
    assert np.array_equal(back["actions"], message["actions"]) and back["actions"].dtype == np.float32
    assert back["nested"]["risk"] == 0.25 and back["nested"]["text"] == "reach"
    with pytest.raises(ValueError, match="dtype object"):
        wire.packb({"x": np.array([object()])})


@pytest.fixture(scope="module")
def served(toy_checkpoints, toy_demos, tmp_path_factory):
    """A toy checkpoint with a JCAC set, and its observation from a real toy-suite env."""
    from fabrivla_rl.envs.factory import make_control_env
    from fabrivla_rl.studies.jcac.calibrate import calibrate_policy

    root = tmp_path_factory.mktemp("serve")
    calibrate_policy(toy_checkpoints[0], toy_demos, root / "jcac", epochs=3, progress=False, say=lambda *a: None)
    env = make_control_env(REFERENCE, TASKS[0], image_size=(28, 28))
    obs = env.reset(seed=3)
    env.close()
    return toy_checkpoints[0], str(root / "jcac" / "calibration_transformer.json"), obs


def _request(obs, task=TASKS[0], seed=11) -> dict:
    images = obs.get(keys.IMAGE_KEY)
    request = {f"observation/image/{c}": images[c].permute(1, 2, 0).numpy() for c in images.keys()}
    return {**request, "observation/state": obs.get(keys.STATE_KEY).numpy(), "task": task, "noise_seed": seed}


def _in_process(policy, jcac, obs, seed):
    from fabrivla_rl.policies.loading import load_collection_policy
    from tests.toy_suite import SUITE

    torch.set_num_threads(1)
    td = obs.select(keys.IMAGE_KEY, keys.STATE_KEY).clone()
    td.set(keys.INSTRUCTION_KEY, SUITE.instructions[TASKS[0]])
    td.set(keys.NOISE_SEED_KEY, torch.tensor(seed, dtype=torch.int64))
    return load_collection_policy(policy, jcac=jcac).module(td)


class Server:
    """``fabrivla-rl serve`` in a subprocess on a free loopback port."""

    def __init__(self, *args, port: str = "0"):
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
        self.process = subprocess.Popen(
            [sys.executable, "-m", "fabrivla_rl.cli", "serve", "--port", port, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            cwd=ROOT,
        )
        line = self.process.stdout.readline()
        assert line.startswith("serving "), line + self.process.stdout.read()
        self.uri = line.split(" on ", 1)[1].split()[0]

    def client(self):
        return openpi.WebsocketClientPolicy(self.uri)

    def stop(self):
        self.process.terminate()
        self.process.wait(timeout=30)


@pytest.fixture(scope="module")
def server(served):
    policy, jcac, _ = served
    s = Server("--policy", policy, "--jcac", jcac)
    yield s
    s.stop()


def test_openpis_client_gets_what_an_in_process_query_gives(served, server):
    policy, jcac, obs = served
    client = server.client()
    meta = client.get_server_metadata()
    assert meta["policy_fingerprint"] and meta["calibration_fingerprint"] and meta["n_exec"] >= 1
    assert set(meta["request"]) >= {"observation/state", "prompt", "noise_seed"}
    answer = client.infer(_request(obs, seed=11))
    local = _in_process(policy, jcac, obs, 11)
    assert np.array_equal(answer["actions"], local.get(keys.ACTION_KEY).numpy())  # bit-equal
    assert np.array_equal(answer["jcac"]["radius"], local.get((keys.JCAC_KEY, "radius")).numpy())
    assert answer["jcac"]["max_radius"] == float(local.get((keys.JCAC_KEY, "max_radius")))
    assert answer["policy_fingerprint"] == meta["policy_fingerprint"]
    from fabrivla_rl.policies.jcac import Calibration

    sigma = float(local.get((keys.JCAC_KEY, "sigma")).max())
    assert answer["risk"] == pytest.approx(Calibration.load(jcac).risk(TASKS[0], sigma))
    # the noise seed fixes the query; another seed gives another prefix
    assert np.array_equal(client.infer(_request(obs, seed=11))["actions"], answer["actions"])
    assert not np.array_equal(client.infer(_request(obs, seed=12))["actions"], answer["actions"])


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda r: r.pop("observation/state"), "missing 'observation/state'"),
        (lambda r: r.update({"observation/state": np.tile(r["observation/state"], 2)}), "must be ("),
        (lambda r: r.update({"observation/state": np.zeros(4, np.int64)}), "float numpy array"),
        (lambda r: r.update({k: v.astype(np.float32) for k, v in r.items() if "image" in k}), "must be uint8"),
        (lambda r: r.update({k: v[..., :2] for k, v in r.items() if "image" in k}), "(H, W, 3)"),
        (lambda r: r.update({k: np.zeros((2000, 8, 3), np.uint8) for k in r if "image" in k}), "at most 1024"),
        (lambda r: r.update({"task": "fly"}), "unknown task 'fly'"),
        (lambda r: r.update({"noise_seed": 1.5}), "must be an integer"),
    ],
    ids=["no-state", "state-shape", "state-dtype", "image-dtype", "image-shape", "oversize", "task", "seed"],
)
def test_a_bad_request_gets_an_error_and_the_server_serves_the_next(served, server, change, message):
    _, _, obs = served
    client = server.client()
    bad = _request(obs)
    change(bad)
    with pytest.raises(RuntimeError, match="bad request") as err:
        client.infer(bad)
    assert message in str(err.value)
    assert client.infer(_request(obs))["actions"].shape[-1] > 0  # the same connection goes on


def test_batching_answers_concurrent_clients_within_tolerance(served):
    policy, jcac, obs = served
    s = Server("--policy", policy, "--jcac", jcac, "--batch-wait-ms", "300", "--max-batch", "4")
    try:
        clients = [s.client() for _ in range(3)]
        answers, start = [None] * 3, threading.Barrier(3)

        def ask(i):
            start.wait()
            answers[i] = clients[i].infer(_request(obs, seed=20 + i))

        threads = [threading.Thread(target=ask, args=(i,)) for i in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
        assert max(a["server_timing"]["batch_size"] for a in answers) >= 2  # they went in together
        for i, answer in enumerate(answers):
            local = _in_process(policy, jcac, obs, 20 + i)
            # a batched forward may round differently from one row alone; 1e-4 of the action scale
            np.testing.assert_allclose(answer["actions"], local.get(keys.ACTION_KEY).numpy(), atol=1e-4, rtol=0)
            np.testing.assert_allclose(
                answer["jcac"]["radius"], local.get((keys.JCAC_KEY, "radius")).numpy(), atol=1e-4
            )
    finally:
        s.stop()


def test_requests_are_checked_in_process_too():
    from fabrivla_rl.policies.loading import load_collection_policy

    server = PolicyServer(load_collection_policy("random", suite=REFERENCE))
    with pytest.raises(RequestError, match="a request is a dict"):
        server.infer([1, 2])
    assert server.metadata()["calibration"] is None


@pytest.mark.parametrize("batch_wait_s", [0.0, 0.01])
def test_every_query_runs_on_the_thread_the_policy_was_built_on(served, batch_wait_s):
    """A second thread running torch's kernels made every query ~3.5x slower (benchmarks/bench_policy_thread.py)."""
    import asyncio

    from fabrivla_rl.policies.loading import load_collection_policy
    from fabrivla_rl.serving.server import policy_thread, run_server

    thread = policy_thread()
    server = thread.submit(lambda: PolicyServer(load_collection_policy("random", suite=REFERENCE))).result()
    built_on = thread.submit(threading.get_ident).result()
    ran_on, answer_exclusive = [], server.run_exclusive
    server.run_exclusive = lambda *a: ran_on.append(threading.get_ident()) or answer_exclusive(*a)
    loop, stop, ports = asyncio.new_event_loop(), None, []

    async def main():
        nonlocal stop
        stop = asyncio.Event()
        await run_server(server, port=0, batch_wait_s=batch_wait_s, ready=ports.append, stop=stop, thread=thread)

    background = threading.Thread(target=loop.run_until_complete, args=(main(),))
    background.start()
    try:
        deadline = time.time() + 60
        while not ports and time.time() < deadline:
            time.sleep(0.05)
        client = openpi.WebsocketClientPolicy(f"ws://127.0.0.1:{ports[0]}")
        for seed in (1, 2, 3):
            assert client.infer(_request(served[2], seed=seed))["actions"].ndim == 2
    finally:
        loop.call_soon_threadsafe(stop.set)
        background.join(timeout=60)
        thread.shutdown()
    assert len(ran_on) == 3 and set(ran_on) == {built_on} != {threading.get_ident()}


def test_serve_refuses_a_public_address_and_bad_settings_in_one_line(capsys):
    from fabrivla_rl.cli import main

    assert main(["serve", "--policy", "random", "--host", "0.0.0.0"]) == 2
    assert "add --public" in capsys.readouterr().err
    assert main(["serve", "--policy", "random", "--port", "70000"]) == 2
    assert "--port must be in 0..65535" in capsys.readouterr().err


def _collect(policy, jcac, out, workers, episodes=2):
    from fabrivla_rl.cli import main

    return main(
        [
            "collect",
            "--suite",
            REFERENCE,
            "--policy",
            policy,
            "--jcac",
            jcac,
            "--tasks",
            "all",
            "--episodes",
            str(episodes),
            "--image-size",
            "28",
            "--workers",
            str(workers),
            "--no-progress",
            "--out",
            str(out),
        ]
    )


@pytest.fixture(scope="module")
def local_run(served, tmp_path_factory):
    """``local_run(workers, episodes)``: the local collection the remote ones are compared with, made once."""
    policy, jcac, _ = served
    made = {}

    def get(workers: int, episodes: int = 2):
        if (workers, episodes) not in made:
            out = tmp_path_factory.mktemp(f"local_{workers}w_{episodes}e") / "run"
            assert _collect(policy, jcac, out, workers, episodes=episodes) == 0
            made[workers, episodes] = out
        return made[workers, episodes]

    return get


def _same_rows(a, b):
    from fabrivla_rl.data import RunBuffer

    ta, tb = RunBuffer(a).decisions(), RunBuffer(b).decisions()
    assert len(ta) == len(tb) > 0
    for key in ta.keys(include_nested=True, leaves_only=True):
        if key != "latency_s":
            torch.testing.assert_close(ta[key], tb[key], rtol=0, atol=0, equal_nan=True, msg=str(key))
    assert [(e.item, e.success) for e in RunBuffer(a).episode_rows()] == [
        (e.item, e.success) for e in RunBuffer(b).episode_rows()
    ]


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_a_collection_through_the_server_equals_the_local_one_row_for_row(served, server, local_run, tmp_path, workers):
    _, jcac, _ = served
    assert _collect(server.uri, jcac, tmp_path / "remote", workers) == 0
    _same_rows(local_run(workers), tmp_path / "remote")
    from fabrivla_rl.data import RunBuffer

    label = RunBuffer(tmp_path / "remote").settings()["policy"]
    assert label.startswith(f"served by {server.uri} (") and label.count(" + JCAC ") == 1, label
    assert policy_from_label(label) is None  # reproduce cannot load a served policy from its label


@pytest.mark.slow
def test_a_collection_through_a_batching_server_has_the_local_episode_outcomes(served, local_run, tmp_path):
    """Two workers' frames share the server's policy calls: the same outcomes, decisions within 1e-4."""
    from fabrivla_rl.data import RunBuffer

    policy, jcac, _ = served
    s = Server("--policy", policy, "--jcac", jcac, "--batch-wait-ms", "100", "--max-batch", "8")
    try:
        assert _collect(s.uri, jcac, tmp_path / "remote", 2) == 0
    finally:
        s.stop()
    local, remote = RunBuffer(local_run(2)), RunBuffer(tmp_path / "remote")
    outcome = lambda run: [(e.item, e.success, e.first_success_step, e.length, e.decisions) for e in run.episode_rows()]  # noqa: E731
    assert outcome(local) == outcome(remote)
    a, b = local.decisions(), remote.decisions()
    assert len(a) == len(b) > 0
    for key in ("prefix", "max_radius"):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=1e-4, msg=key)


@pytest.mark.slow
def test_a_server_that_goes_away_keeps_complete_episodes_and_the_run_resumes(served, local_run, tmp_path, capsys):
    from fabrivla_rl.data import RunBuffer

    policy, jcac, _ = served
    s = Server("--policy", policy, "--jcac", jcac)
    port = s.uri.rsplit(":", 1)[1]
    out = tmp_path / "remote"
    result = {}
    worker = threading.Thread(target=lambda: result.update(rc=_collect(s.uri, jcac, out, 1, episodes=4)))
    worker.start()
    episodes = out / "episodes"
    deadline = time.time() + 300
    while time.time() < deadline and not (episodes.exists() and len(list(episodes.iterdir())) >= 1):
        time.sleep(0.2)
    s.process.kill()  # the server dies mid-run
    s.process.wait()
    worker.join(timeout=300)
    err = capsys.readouterr().err
    assert result["rc"] == 2 and ("went away" in err or "closed the connection" in err), err
    kept = RunBuffer(out).episode_rows()
    assert 1 <= len(kept) < 8 and RunBuffer(out).verify() == {}
    again = Server("--policy", policy, "--jcac", jcac, port=port)
    try:
        assert _collect(again.uri, jcac, out, 1, episodes=4) == 0
    finally:
        again.stop()
    _same_rows(local_run(1, episodes=4), out)
