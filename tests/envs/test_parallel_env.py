"""make_parallel_env: the same data as the envs stepped one by one, and a parent that does not spin."""

import functools
import time

import pytest
import torch
from torchrl.envs import ExcludeTransform

from fabrivla_rl import keys
from fabrivla_rl.envs import make_decision_env, make_parallel_env
from tests.conftest import SMALL
from tests.render_threads import HAS_PROC, in_fresh_process, llvmpipe_threads

MAKE = functools.partial(make_decision_env, "mt50", "reach-v3", n_exec=5, image_size=SMALL)
ACTIONS = torch.linspace(-1.0, 1.0, 3 * 2 * 5 * 4).reshape(3, 2, 5, 4)


def _serial_outputs(n_envs: int) -> list:
    """Each step's outputs of ``n_envs`` fresh envs stepped in this process, stacked."""
    envs = [MAKE() for _ in range(n_envs)]
    try:
        tds = [env.reset() for env in envs]
        outs = []
        for actions in ACTIONS:
            for i, env in enumerate(envs):
                tds[i].set(keys.ACTION_KEY, actions[i])
                outs.append(env.step(tds[i].clone())["next"])
        return outs
    finally:
        for env in envs:
            env.close()


@pytest.mark.slow
@pytest.mark.parametrize("use_buffers", [True, False])
def test_parallel_steps_match_the_envs_stepped_one_by_one(use_buffers):
    serial = _serial_outputs(2)
    env = make_parallel_env(2, MAKE, use_buffers=use_buffers)
    try:
        td = env.reset()
        for step, actions in enumerate(ACTIONS):
            td.set(keys.ACTION_KEY, actions)
            out = env.step(td)["next"]
            for i in range(2):
                expected = serial[2 * step + i]
                assert torch.equal(out[i][(*keys.IMAGE_KEY, "corner2")], expected[(*keys.IMAGE_KEY, "corner2")])
                assert torch.equal(out[i][keys.PRIVILEGED_OBS_KEY], expected[keys.PRIVILEGED_OBS_KEY])
                assert out[i][keys.INSTRUCTION_KEY] == expected[keys.INSTRUCTION_KEY]
            td = out
    finally:
        env.close()


def _make_without_text(image_size):
    """A decision env with no text outputs: its workers send no pipe message after a step."""
    env = MAKE(image_size=image_size)
    env.append_transform(ExcludeTransform(keys.INSTRUCTION_KEY))
    return env


@pytest.mark.slow
@pytest.mark.parametrize("text", [True, False], ids=["text-outputs", "tensors-only"])
def test_parent_sleeps_while_shared_memory_workers_step(text):
    """TorchRL's own wait spin-polls (parent CPU time = wall time); ours sleeps.

    With text outputs the workers' pipe messages wake the parent; without, it polls at
    growing intervals. Polling every 0.5 ms cost ~7 % of a core (and slowed the workers).
    """
    make = functools.partial(MAKE if text else _make_without_text, image_size=(224, 224))
    env = make_parallel_env(2, make)
    try:
        assert bool(env.__dict__.get("_non_tensor_keys")) is text
        td = env.reset()
        wall, cpu = time.perf_counter(), time.process_time()
        for actions in ACTIONS:
            td.set(keys.ACTION_KEY, actions)
            td = env.step(td)["next"]
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    finally:
        env.close()
    assert wall > 0.2  # three steps with renders: the workers really worked
    # measured: 2 % with text outputs, 4 % without; spinning is 100 %, 0.5 ms polls 7 %
    assert cpu < (0.05 if text else 0.10) * wall, f"parent used {cpu:.2f} s of CPU over {wall:.2f} s of waiting"


def _render_threads_after(build_parallel_env_first: bool) -> int:
    """In this (fresh) process: optionally build and close a 2-worker env, then render here; llvmpipe's threads."""
    if build_parallel_env_first:
        make_parallel_env(2, MAKE).close()
    env = MAKE()
    env.reset()
    env.close()
    return llvmpipe_threads()


@pytest.mark.slow
def test_this_process_keeps_its_render_threads_after_building_a_parallel_env():
    """llvmpipe fixes a process's render threads at its first GL context; a parallel env must not lower ours."""
    if not HAS_PROC:
        pytest.skip("counts threads through /proc (Linux)")
    alone = in_fresh_process(_render_threads_after, False)
    after_parallel = in_fresh_process(_render_threads_after, True)
    assert alone >= 1
    assert after_parallel == alone
