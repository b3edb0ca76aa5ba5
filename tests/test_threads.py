"""The thread budget: one rule for every process of a run, never more compute threads than cores,
one override, recorded by every run, and the only place that sets torch's thread count."""

import json
import re
from pathlib import Path

import pytest
import torch

from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.threads import LAYOUTS, OVERRIDE, RECORD_FILE, applied, budget

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def no_override(monkeypatch):
    monkeypatch.delenv(OVERRIDE, raising=False)  # the tests' conftest pins one thread through it


@pytest.mark.parametrize("layout", LAYOUTS)
def test_no_layout_puts_more_compute_threads_than_cores_on_the_machine(layout, no_override):
    """What runs at once: the policy (or trainer) with its data workers, or the env workers with their
    renderers (and, policy-in-workers, their policies). One thread a process is the floor: only where
    the processes outnumber the cores may the threads."""
    for cores in range(1, 17):
        for workers in range(0, 9):
            for data_workers in (0, 1, 2):
                b = budget(layout, env_workers=workers, data_workers=data_workers, cores=cores)
                assert min(b.policy_threads, b.worker_threads, b.render_threads) >= 1
                if layout == "train":
                    assert b.policy_threads + data_workers <= max(cores, 1 + data_workers)
                else:
                    assert b.policy_threads == 1
                if workers:
                    per_worker = max(b.worker_threads, b.render_threads)
                    assert workers * per_worker <= max(cores, workers), (layout, cores, workers)


def test_a_process_that_answers_queries_gets_one_thread_and_a_trainer_the_rest(no_override):
    assert budget("query", env_workers=2, cores=2).policy_threads == 1
    assert budget("query", cores=16).policy_threads == 1  # small kernels: a team only waits at barriers
    assert budget("train", cores=8).policy_threads == 8
    assert budget("train", data_workers=2, cores=8).policy_threads == 6
    assert budget("policy-in-workers", env_workers=4, cores=16).worker_threads == 4
    assert budget("query", env_workers=4, cores=16).render_threads == 4
    assert budget("query", cores=4).rule == "budget"


def test_one_option_overrides_the_budget_and_legacy_selects_the_old_rule(monkeypatch):
    monkeypatch.setenv(OVERRIDE, "3")
    chosen = budget("query", env_workers=2, cores=2)
    assert (chosen.policy_threads, chosen.rule) == (3, "override")
    monkeypatch.setenv(OVERRIDE, "legacy")
    monkeypatch.setenv("OMP_NUM_THREADS", "5")
    assert (budget("query", cores=2).policy_threads, budget("query", cores=2).rule) == (5, "legacy")
    for bad in ("0", "many", "-2"):
        monkeypatch.setenv(OVERRIDE, bad)
        with pytest.raises(ConfigurationError, match=f"{OVERRIDE}='{re.escape(bad)}': give a positive"):
            budget("query")


def test_applied_puts_the_budget_in_force_and_restores_the_previous_count(no_override):
    before = torch.get_num_threads()
    with applied(budget("train", cores=2)) as chosen:
        assert torch.get_num_threads() == chosen.policy_threads == 2
    assert torch.get_num_threads() == before


def test_nothing_but_the_budget_sets_torchs_thread_count():
    callers = [
        f"{p.relative_to(ROOT)}:{n}"
        for p in (ROOT / "fabrivla_rl").rglob("*.py")
        if p.name != "threads.py"
        for n, line in enumerate(p.read_text().splitlines(), 1)
        if "set_num_threads(" in line and not line.lstrip().startswith("#")
    ]
    assert callers == []


def test_the_serving_policy_thread_runs_at_the_budgets_count(no_override):
    from fabrivla_rl.serving.server import policy_thread

    thread = policy_thread()
    try:
        assert thread.submit(torch.get_num_threads).result() == budget("query").policy_threads
    finally:
        thread.shutdown()


def test_a_collection_records_its_budget_and_gives_this_process_its_threads_back(tmp_path):
    from fabrivla_rl.collectors import CollectConfig, build_plan, collect
    from fabrivla_rl.policies import NoisyExpertPolicy

    torch.set_num_threads(2)
    try:
        plan = build_plan("mt50", ["reach-v3"], 1)
        config = CollectConfig(image_size=32, max_episode_steps=20, thumbnail_size=8)
        collect(plan, tmp_path / "run", NoisyExpertPolicy("mt50", 5, noise_std=0.1), config, progress=False)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)
    record = json.loads((tmp_path / "run" / RECORD_FILE).read_text())
    assert record == budget("query").record() and record["rule"] == "override"  # the tests' FABRIVLA_THREADS=1
