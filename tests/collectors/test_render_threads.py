"""Software-render threads of Ray workers: within the CPUs Ray reserved for them.

llvmpipe starts one render thread per core in every process and fixes the count when the
process creates its first GL context. Ray starts its workers itself, so the env factory
sets the count in the worker before it builds a simulator, and leaves the process that
made it alone.
"""

import os

import pytest

from fabrivla_rl.collectors import CollectConfig, build_plan
from fabrivla_rl.collectors.backends import PolicySource, make_collector, start_ray, stop_ray
from fabrivla_rl.collectors.claims import FileClaimBoard
from fabrivla_rl.collectors.plan_env import PlanEnvFactory
from fabrivla_rl.policies import NoisyExpertPolicy
from tests.render_threads import HAS_PROC, descendant_pids, in_fresh_process, llvmpipe_threads

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not HAS_PROC, reason="counts threads through /proc (Linux)"),
    pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="with one core every share is the default"),
    pytest.mark.skipif("LP_NUM_THREADS" in os.environ, reason="the user's LP_NUM_THREADS wins"),
]
CONFIG = CollectConfig(image_size=32, max_episode_steps=20, workers=2, backend="ray")


def factory(tmp_path, render_threads=None) -> PlanEnvFactory:
    plan = build_plan("mt50", ["reach-v3"], 1)
    board = FileClaimBoard(tmp_path / ".claims")
    board.reset([it.item for it in plan])
    return PlanEnvFactory(list(plan), board, CONFIG.n_exec, CONFIG.env_kwargs(), render_threads=render_threads)


def build_and_count(make_env=None, tmp_path=None) -> int:
    """In a fresh process: build an env with ``make_env`` (or a factory made here), then count render threads."""
    env = (make_env or factory(tmp_path, render_threads=1))()
    env.reset()
    threads = llvmpipe_threads()
    env.close()
    return threads


def test_the_factory_sets_the_share_in_other_processes_only(tmp_path):
    made_here = factory(tmp_path, render_threads=1)
    assert in_fresh_process(build_and_count, made_here) == 1  # a worker: its share
    # the process that made the factory (a collector's spec env) keeps llvmpipe's default
    assert in_fresh_process(build_and_count, None, tmp_path) > 1


def test_ray_workers_render_with_the_one_cpu_ray_reserved_for_each(tmp_path):
    start_ray(CONFIG)
    try:
        collector = make_collector(CONFIG, factory(tmp_path), PolicySource(NoisyExpertPolicy("mt50", 5, noise_std=0.1)))
        try:
            next(iter(collector))  # a worker has built and rendered
            counts = [n for n in map(llvmpipe_threads, descendant_pids()) if n]
        finally:
            collector.shutdown()
    finally:
        stop_ray()
    assert counts and counts == [1] * len(counts)
