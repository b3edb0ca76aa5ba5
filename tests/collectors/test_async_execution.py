"""Execution with a latency budget of d control steps: the deferred tail, the offset chunk, serial = concurrent."""

import threading
import time

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, StepCounter, TransformedEnv

from fabrivla_rl import keys
from fabrivla_rl.collectors import CollectConfig, RunBuffer, build_plan, collect
from fabrivla_rl.collectors.plan_env import PlanEnv
from fabrivla_rl.envs import ChunkExecutor, make_decision_env
from fabrivla_rl.envs.cloning import cloned
from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv
from fabrivla_rl.errors import ConfigurationError, EnvError
from fabrivla_rl.policies import NoisyExpertPolicy
from fabrivla_rl.policies.latency import LatencyOffset, with_latency
from tests.collectors.test_closed_loop import assert_same_buffers

N, D = 5, 2  # H_e and the latency budget
SIZE = (32, 32)


def _prefix(k: int) -> torch.Tensor:
    """A distinct, in-range prefix per decision."""
    return (torch.linspace(-0.6, 0.6, N * 4).reshape(N, 4) * (-1) ** k + 0.05 * k).float()


def _reference_steps(actions: list[torch.Tensor], seed: int, horizon: int) -> list[np.ndarray]:
    """The privileged observation after each control step of a plain, one-action-at-a-time episode."""
    env = MetaWorldEnv("reach-v3", cameras=(), max_episode_steps=horizon)
    env.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))
    out = [None]
    for a in actions:
        done, _ = env.control_step(a)
        out.append(env.control_output(render=False)[keys.PRIVILEGED_OBS_KEY].numpy())
        if done:
            break
    env.close()
    return out


def _episode(concurrent: bool, horizon: int, decisions: int = 5, cameras=("corner2",)):
    env = make_decision_env(
        "mt50",
        "reach-v3",
        n_exec=N,
        latency_steps=D,
        concurrent=concurrent,
        cameras=cameras,
        image_size=SIZE,
        max_episode_steps=horizon,
    )
    td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: 5}))
    outs = []
    for k in range(decisions):
        renders = env.base_env.render_count
        td["action"] = _prefix(k)
        td = env.step(td)["next"]
        outs.append(td.clone())
        if cameras:
            assert env.base_env.render_count - renders == 1  # one render per decision, as at d = 0
        if td["done"].item():
            break
    env.close()
    return outs


@pytest.mark.parametrize("concurrent", [False, True])
def test_the_tail_is_deferred_and_the_observation_is_rendered_after_the_head(concurrent):
    outs = _episode(concurrent, horizon=100, cameras=())
    # the true action sequence: prefix 0, prefix 1, ... back to back
    sequence = [a for k in range(len(outs)) for a in _prefix(k)]
    truth = _reference_steps(sequence, seed=5, horizon=100)
    for k, td in enumerate(outs):
        steps, executed = int(td[keys.EXECUTED_STEPS_KEY]), td[keys.EXECUTOR_KEY]["executed_actions"]
        assert steps == (N - D if k == 0 else N)
        t = N * (k + 1) - D  # rendered d steps before prefix k ends
        assert int(td[keys.STEP_COUNT_KEY]) == t
        assert np.array_equal(td[keys.PRIVILEGED_OBS_KEY].numpy(), truth[t])
        head = _prefix(k)[: N - D]
        if k == 0:
            assert torch.equal(executed[: N - D], head) and not executed[N - D :].any()
        else:  # the tail of prefix k-1, then the head of prefix k
            assert torch.equal(executed[:D], _prefix(k - 1)[N - D :]) and torch.equal(executed[D:], head)


def test_an_episode_that_ends_inside_the_tail_runs_nothing_of_the_new_prefix():
    runs = {c: _episode(c, horizon=14) for c in (False, True)}  # decisions end at 3, 8, 13; the tail reaches 14
    for outs in runs.values():
        last = outs[-1]
        assert len(outs) == 4 and last["done"].item() and last["truncated"].item()
        assert int(last[keys.STEP_COUNT_KEY]) == 14 and int(last[keys.EXECUTED_STEPS_KEY]) == 1
        executed = last[keys.EXECUTOR_KEY]["executed_actions"]
        assert torch.equal(executed[0], _prefix(2)[N - D]) and not executed[1:].any()
    for a, b in zip(*runs.values()):  # serial and concurrent: the same transitions
        for key in (
            keys.PRIVILEGED_OBS_KEY,
            keys.IMAGE_KEY + ("corner2",),
            (keys.EXECUTOR_KEY, "executed_actions"),
            keys.STEP_COUNT_KEY,
            "done",
        ):
            assert torch.equal(a[key], b[key]), key
    # ending inside the head leaves no tail: the episode ends at the horizon exactly
    outs = _episode(True, horizon=12, cameras=())
    assert int(outs[-1][keys.STEP_COUNT_KEY]) == 12 and int(outs[-1][keys.EXECUTED_STEPS_KEY]) == 4


def test_reset_cloning_and_errors_handle_a_pending_tail():
    env = make_decision_env("mt50", "reach-v3", n_exec=N, latency_steps=D, cameras=(), max_episode_steps=100)
    td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: 2}))
    td["action"] = _prefix(0)
    td = env.step(td)["next"]
    td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: 2}))  # discards the tail in flight
    td["action"] = _prefix(0)
    first = env.step(td)["next"]
    assert int(first[keys.EXECUTED_STEPS_KEY]) == N - D and int(first[keys.STEP_COUNT_KEY]) == N - D
    # a look-ahead by cloning (the tail still in flight) leaves the episode unchanged, bit for bit
    base, step = env.base_env, env.base_env.control_step

    def slow_step(action):  # the look-ahead's own tail is still running when the block ends
        time.sleep(0.01)
        return step(action)

    with cloned(env):
        base.__dict__["control_step"] = slow_step
        first["action"] = -_prefix(4)
        env.step(first)
    assert not [t for t in threading.enumerate() if t.name == "chunk-tail"]  # joined before the restore
    del base.__dict__["control_step"]
    first["action"] = _prefix(1)
    after = env.step(first)["next"]
    plain = _reference_steps([*_prefix(0), *_prefix(1)], seed=2, horizon=100)
    assert np.array_equal(after[keys.PRIVILEGED_OBS_KEY].numpy(), plain[2 * N - D])
    # an error in the tail's thread is raised at the next step, naming the env (serial: the same)
    for concurrent in (True, False):
        env = make_decision_env("mt50", "reach-v3", n_exec=N, latency_steps=D, concurrent=concurrent, cameras=())
        td = env.reset()
        td["action"] = torch.cat([_prefix(0)[: N - 1], torch.full((1, 4), float("nan"))])
        td = env.step(td)["next"]
        td["action"] = _prefix(1)
        with pytest.raises(EnvError, match=r"reach-v3: the deferred tail of the previous prefix failed: .*non-finite"):
            env.step(td)
        env.close()


def test_bad_latency_settings_are_clear_errors():
    with pytest.raises(ConfigurationError, match=r"0\.\.4"):
        ChunkExecutor(5, latency_steps=5)
    with pytest.raises(ConfigurationError, match=r"0\.\.4"):
        ChunkExecutor(5, latency_steps=-1)
    with pytest.raises(ConfigurationError, match="replanning"):
        ChunkExecutor(5, latency_steps=2, variable_length=True)
    with pytest.raises(ConfigurationError, match="control-step transforms sit beneath the executor .StepCounter"):
        make_decision_env("mt50", "reach-v3", cameras=(), latency_steps=2, control_transforms=[StepCounter()])
    with pytest.raises(ConfigurationError, match="PointMassEnv does not implement the lean control-step protocol"):
        make_decision_env("tests.toy_suite:SUITE", "reach-left", n_exec=5, latency_steps=2)
    executor = ChunkExecutor(5, latency_steps=2)
    env = TransformedEnv(MetaWorldEnv("reach-v3", cameras=()), Compose(StepCounter(), executor))
    td = env.reset()
    td["action"] = torch.zeros(5, 4)
    with pytest.raises(ConfigurationError, match="needs the lean path"):
        env.step(td)
    with pytest.raises(ConfigurationError, match="replanning"):
        CollectConfig(latency_steps=2, replan_threshold=1.0)
    with pytest.raises(ConfigurationError, match="expert references"):
        CollectConfig(latency_steps=2, reference_fraction=0.5)
    with pytest.raises(ConfigurationError, match=r"0\.\.4"):
        CollectConfig(latency_steps=5).for_suite("mt50")
    plan = build_plan("mt50", ["reach-v3"], 1)
    with pytest.raises(ConfigurationError, match="expert references"):
        PlanEnv(list(plan), None, n_exec=5, reference_fraction=0.5, latency_steps=2)
    with pytest.raises(ConfigurationError, match="scripted expert"):
        with_latency(NoisyExpertPolicy("mt50", 5), 2, 5)
    with pytest.raises(ConfigurationError, match=r"delay@1\) cannot be combined"):
        collect(
            build_plan("mt50", ["reach-v3"], 1, conditions=["delay@1"]),
            "unused",
            NoisyExpertPolicy("mt50", 5),
            CollectConfig(latency_steps=2),
        )
    offset = LatencyOffset(2, 5)
    td = TensorDict(
        {
            keys.ACTION_CHUNK_KEY: torch.zeros(6, 4),
            "action": torch.zeros(5, 4),
            keys.PLAN_DECISION_KEY: torch.tensor(1),
        },
        [],
    )
    with pytest.raises(ConfigurationError, match=r"d \+ H_e must be <= H"):
        offset(td)
    with pytest.raises(ConfigurationError, match="writes no action chunk"):
        offset(TensorDict({"action": torch.zeros(5, 4), keys.PLAN_DECISION_KEY: torch.tensor(1)}, []))


def test_latency_is_part_of_the_identity_and_concurrency_is_not():
    assert "latency_steps" not in CollectConfig().identity()
    assert "latency_steps" not in CollectConfig(latency_steps=0, concurrent=False).identity()
    assert CollectConfig(latency_steps=2).identity() == CollectConfig(latency_steps=2, concurrent=False).identity()
    assert CollectConfig(latency_steps=2).identity()["latency_steps"] == 2

    from fabrivla_rl.cli import _collection_config, build_parser

    args = build_parser().parse_args(["collect", "--out", "x", "--latency-steps", "2", "--serial"])
    config = _collection_config(args)
    assert config.latency_steps == 2 and not config.concurrent


# -- closed loop with a (tiny, untrained) FabriVLA policy ----------------------------------
class Recording(TensorDictModuleBase):
    """The policy, recording what each query saw and returned: (item, decision) -> seed, frame, state, chunk."""

    def __init__(self, policy):
        super().__init__()
        self.policy, self.config = policy, policy.config
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys
        self.seen: dict = {}

    def forward(self, td):
        td = self.policy(td)
        key = (int(td[keys.PLAN_ITEM_KEY]), int(td[keys.PLAN_DECISION_KEY]))
        self.seen[key] = {
            "seed": int(td[keys.NOISE_SEED_KEY]),
            "frame": td[keys.IMAGE_KEY]["corner2"].clone(),
            "state": td[keys.STATE_KEY].clone(),
            "chunk": td[keys.ACTION_CHUNK_KEY].clone(),
        }
        return td


@pytest.fixture(scope="module")
def tiny():
    from fabrivla_rl.policies.fabrivla import FabriVLA, preset
    from fabrivla_rl.policies.fabrivla.processor import word_tokenizer

    torch.manual_seed(0)
    model = FabriVLA(preset("tiny"))
    model.action_norm.fit(torch.tensor([[-1.0] * 4, [1.0] * 4]))
    model.state_norm.fit(torch.tensor([[-0.5, 0.3, 0.0, -1.0], [0.5, 0.9, 0.3, 1.0]]))
    return model, word_tokenizer(256)


PLAN = build_plan("mt50", ["reach-v3"], 2)


def _run(tiny, root, name, **config):
    from fabrivla_rl.policies.fabrivla import FabriVLAPolicy

    torch.set_num_threads(1)
    model, tokenizer = tiny
    policy = Recording(FabriVLAPolicy(model, tokenizer, n_exec=N))
    # 30 steps: decisions end at 3, 8, ..., 28, and the last tail reaches the horizon
    settings = (
        dict(n_exec=N, cameras=model.config.cameras, image_size=32, max_episode_steps=30, thumbnail_size=8, workers=1)
        | config
    )
    collect(PLAN, root / name, policy, CollectConfig(**settings), progress=False)
    return RunBuffer(root / name), policy.seen


THREADS: list[str] = []  # the threads deferred tails ran in
SETTINGS = {
    "sync": {},
    "d0": {"latency_steps": 0, "concurrent": False},
    "concurrent": {"latency_steps": D},
    "serial": {"latency_steps": D, "concurrent": False},
}


@pytest.fixture(scope="module")
def runs(tiny, tmp_path_factory):
    import threading

    from fabrivla_rl.envs import deferred

    def recorded(env, rows, run=deferred.run_actions):
        THREADS.append(threading.current_thread().name)
        return run(env, rows)

    root = tmp_path_factory.mktemp("async")
    out = {}
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(deferred, "run_actions", recorded)
        for name, config in SETTINGS.items():
            THREADS.clear()
            out[name] = (*_run(tiny, root, name, **config), list(THREADS))
    return out


def test_latency_zero_reproduces_synchronous_collection_bit_for_bit(runs):
    assert len(runs["sync"][0].decisions()) > 10 and not runs["sync"][2] and not runs["d0"][2]
    assert_same_buffers(runs["sync"][0], runs["d0"][0])


def test_concurrent_and_serial_runs_are_the_same_run(runs, tiny, tmp_path):
    (a, seen_a, threads_a), (b, seen_b, threads_b) = runs["concurrent"], runs["serial"]
    # 2 episodes x 6 tails; in the tail's thread, or in the collecting one
    assert threads_a == ["chunk-tail"] * 12 and threads_b == ["MainThread"] * 12
    assert_same_buffers(a, b)  # prefixes, executed actions, states, thumbnails, outcomes
    assert seen_a.keys() == seen_b.keys()
    for key, x in seen_a.items():  # every query saw the same frame, state and noise, and returned the same chunk
        assert all(torch.equal(x[k], seen_b[key][k]) if k != "seed" else x[k] == seen_b[key][k] for k in x), key
    # concurrency is not part of the identity: a serial run resumes (here: finds complete) a concurrent one
    summary = collect(
        PLAN,
        a.root,
        _tiny_policy(tiny),
        CollectConfig(
            n_exec=N,
            cameras=tiny[0].config.cameras,
            image_size=32,
            max_episode_steps=30,
            thumbnail_size=8,
            latency_steps=D,
            concurrent=False,
        ),
        progress=False,
    )
    assert summary["already_done"] == len(PLAN) and summary["ran"] == 0


def _tiny_policy(tiny, n_exec=N):
    from fabrivla_rl.policies.fabrivla import FabriVLAPolicy

    return FabriVLAPolicy(tiny[0], tiny[1], n_exec=n_exec)


def test_the_offset_goes_where_the_prefix_is_made_before_jcac(tiny):
    from tensordict.nn import TensorDictSequential

    from fabrivla_rl.policies.jcac import JCACModule
    from tests.collectors.conftest import jcac_for_expert

    policy = _tiny_policy(tiny)
    composed = with_latency(TensorDictSequential(policy, jcac_for_expert()), D, N)
    assert [type(m) for m in composed.module] == [type(policy), LatencyOffset, JCACModule]
    assert [type(m) for m in with_latency(policy, D, N).module] == [type(policy), LatencyOffset]
    with pytest.raises(ConfigurationError, match=r"past the policy's chunk horizon H=8"):
        with_latency(policy, 4, N)  # tiny: H = 8 < 4 + 5


def test_chunks_are_executed_from_index_d_after_the_first_decision(runs):
    buffer, seen, _ = runs["concurrent"]
    sync = runs["sync"][0].decisions()
    for row in buffer.episode_rows():
        table = buffer.episode_decisions(row.item)
        prefix, executed, steps = table["prefix"], table["executed"], table["executed_steps"]
        assert row.length == 30 and int(steps.sum()) == 30
        assert steps.tolist() == [N - D] + [N] * 5 + [D]  # the episode ends inside the last tail
        assert table["step"].tolist() == [0] + [N * k - D for k in range(1, 7)]  # where each query's frame was
        for k in range(len(table)):
            chunk = seen[row.item, k]["chunk"]
            assert torch.equal(prefix[k], chunk[D * (k > 0) : D * (k > 0) + N, :4])
            head = executed[k, D * (k > 0) : int(steps[k])]
            assert torch.equal(head, prefix[k, : len(head)].clamp(-1, 1))  # after the tail: chunk[d:...]
            if k:  # first d executed actions: the last d entries of prefix k-1
                assert torch.equal(executed[k, :D], prefix[k - 1, N - D :].clamp(-1, 1))
    # decision 0 is the synchronous query (same frame, same noise): same prefix
    first = buffer.decisions()["decision"] == 0
    assert torch.equal(buffer.decisions()["prefix"][first], sync["prefix"][sync["decision"] == 0])
    assert buffer.settings()["latency_steps"] == D and "latency_steps" not in runs["sync"][0].settings()
    assert not any(r.failed for r in buffer.episode_rows())
