"""The single-frame expert-state builder: same frames as a rendered run, worker-independent, resumable."""

from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict

from fabrivla_rl import keys
from fabrivla_rl.collectors.expert_states import ExpertStateBuild, build_expert_state_decisions, expert_state
from fabrivla_rl.errors import DataError
from fabrivla_rl.policies.fabrivla import FabriVLA, preset, save_policy
from fabrivla_rl.policies.fabrivla.config import for_suite
from fabrivla_rl.policies.fabrivla.processor import word_tokenizer
from fabrivla_rl.policies.jcac.decisions import load_decisions
from fabrivla_rl.policies.loading import load_collection_policy
from tests.toy_suite import REFERENCE, TASKS

QUIET = {"progress": False, "say": lambda *a, **k: None}


def same(a: TensorDict, b: TensorDict) -> bool:
    """Bit-equal tables (unset columns are NaN on both sides)."""
    names = sorted(a.keys(True, True), key=str)
    return names == sorted(b.keys(True, True), key=str) and all(
        torch.equal(a[k].nan_to_num(), b[k].nan_to_num()) if a[k].is_floating_point() else torch.equal(a[k], b[k])
        for k in names
    )


@pytest.mark.parametrize("task, seed", [("pick-place-v3", 120_001), ("push-v3", 120_004)])
def test_the_one_rendered_frame_and_state_equal_a_normally_rendered_runs(task, seed):
    from fabrivla_rl.envs.suites.mt50.env import MetaWorldEnv
    from fabrivla_rl.envs.suites.mt50.expert import ScriptedExpert

    build = ExpertStateBuild("mt50", (task,), "calibration", episodes=1, n_exec=5, image_size=32)
    state = expert_state(build, task, seed)
    t = int(state["step"])
    assert 0 < t <= int(state["length"]) - 5
    env = MetaWorldEnv(task, image_size=(32, 32), render_preset=build.render_preset)  # renders every step
    expert = ScriptedExpert(task)
    td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))
    executed = []
    for k in range(t + 5):
        if k == t:
            assert torch.equal(td.get(keys.IMAGE_KEY)["corner2"], state.get(keys.IMAGE_KEY)["corner2"])
            assert torch.equal(td.get(keys.STATE_KEY), state.get(keys.STATE_KEY))
            assert torch.equal(td.get(keys.PRIVILEGED_OBS_KEY), state.get(keys.PRIVILEGED_OBS_KEY))
        td = env.step(
            TensorDict({keys.ACTION_KEY: torch.from_numpy(expert.act(td.get(keys.PRIVILEGED_OBS_KEY).numpy()))})
        )["next"]
        executed.append(td.get(keys.EXECUTED_ACTION_KEY))
    assert torch.equal(torch.stack(executed[t:]), state["reference"])  # the expert's next H_e actions
    env.close()


@pytest.fixture(scope="module")
def toy_policy(tmp_path_factory):
    config = for_suite(preset("tiny"), REFERENCE)
    torch.manual_seed(0)
    model = FabriVLA(config)
    model.action_norm.fit(torch.tensor([[-1.0, -1.0], [1.0, 1.0]]))
    model.state_norm.fit(torch.tensor([[-0.5, -0.5], [0.5, 0.5]]))
    path = tmp_path_factory.mktemp("toy_policy") / "checkpoint"
    save_policy(model, path)
    word_tokenizer(256, REFERENCE).save_pretrained(path / "tokenizer")
    return load_collection_policy(str(path))


def toy_build(**kw) -> ExpertStateBuild:
    return ExpertStateBuild(
        REFERENCE,
        TASKS,
        "calibration",
        **({"episodes": 7, "n_exec": 4, "cameras": ("top",), "image_size": 28, "chunk": 3} | kw),
    )


def test_decisions_do_not_depend_on_the_number_of_workers(toy_policy, tmp_path):
    one = build_expert_state_decisions(toy_policy, toy_build(), tmp_path / "one", workers=1, **QUIET)
    two = build_expert_state_decisions(toy_policy, toy_build(), tmp_path / "two", workers=2, **QUIET)
    assert len(one) == 14 and same(one, two)
    assert sorted(set(one["seed"].tolist())) == list(range(24, 31))  # the calibration split's first 7 layouts
    assert one["thumbnail", "top"].shape[0] == 14 and one["thumbnail", "top"].float().std() > 0  # what it saw
    table, meta = load_decisions(tmp_path / "two")
    assert (
        same(table.to_tensordict(), two)
        and meta["policy_fingerprint"] == toy_policy.fingerprint
        and meta["split"] == "calibration"
    )
    # a second build of the same policy runs in the same worker processes (no new start-up)
    from fabrivla_rl.collectors import expert_states

    (pool,) = expert_states._POOLS.values()
    pids = set(pool._processes)
    again = build_expert_state_decisions(toy_policy, toy_build(), tmp_path / "again", workers=2, **QUIET)
    assert same(two, again) and list(expert_states._POOLS.values()) == [pool] and set(pool._processes) == pids
    expert_states.close_worker_pools()
    assert not expert_states._POOLS


class CrashAfter:
    """A policy that dies on its ``n``-th call, like a build killed part-way."""

    def __init__(self, module, n: int):
        self.module, self.n, self.calls = module, n, 0

    def __call__(self, td):
        self.calls += 1
        if self.calls == self.n:
            raise KeyboardInterrupt
        return self.module(td)


def test_a_killed_build_resumes_and_gives_the_uninterrupted_table(toy_policy, tmp_path):
    whole = build_expert_state_decisions(toy_policy, toy_build(), tmp_path / "whole", workers=1, **QUIET)
    crashing = CrashAfter(toy_policy.module, 3)
    with pytest.raises(KeyboardInterrupt):
        build_expert_state_decisions(
            replace(toy_policy, module=crashing), toy_build(), tmp_path / "run", workers=1, **QUIET
        )
    committed = sorted(p for p in (tmp_path / "run" / "chunks").glob("*/*") if not p.name.startswith("."))
    assert len(committed) == 2  # the chunks before the crash, complete
    (committed[0].parent / ".tmp-00006-dead").mkdir()  # what a kill during a commit leaves
    counting = CrashAfter(toy_policy.module, 0)
    resumed = build_expert_state_decisions(
        replace(toy_policy, module=counting), toy_build(), tmp_path / "run", workers=1, **QUIET
    )
    assert counting.calls == len(toy_build().chunks()) - 2  # only the missing chunks were built
    assert same(resumed, whole)
    assert not list((tmp_path / "run" / "chunks").glob("*/.tmp-*"))
    with pytest.raises(DataError, match="another build"):
        build_expert_state_decisions(toy_policy, toy_build(episodes=8), tmp_path / "run", workers=1, **QUIET)
