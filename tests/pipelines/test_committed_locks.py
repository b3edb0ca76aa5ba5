"""Every committed study still verifies: its plan file fingerprints to what its lock recorded.

A setting added to a plan class must leave the fingerprint of plans declared before it alone
(e.g. ``max_episode_steps`` counts only when set); otherwise every committed lock would refuse
its own study.
"""

import json
from pathlib import Path

import pytest

from fabrivla_rl.pipelines.declared import load_study_plan

ROOT = Path(__file__).resolve().parents[2]
LOCKS = sorted((ROOT / "docs").glob("*/lock.json"))


def test_there_are_committed_locks():
    assert LOCKS


@pytest.mark.parametrize("lock", LOCKS, ids=lambda p: p.parent.name)
def test_the_committed_plan_fingerprints_to_its_lock(lock):
    recorded = json.loads(lock.read_text())["fingerprints"]["plan"]
    assert load_study_plan(lock.parent / "plan.json").fingerprint() == recorded


def test_an_unset_horizon_leaves_the_fingerprint_and_a_set_one_changes_it():
    plan = load_study_plan(ROOT / "docs" / "stress_mt10" / "plan.json")
    from dataclasses import replace

    assert replace(plan, max_episode_steps=None).fingerprint() == plan.fingerprint()
    assert replace(plan, max_episode_steps=200).fingerprint() != plan.fingerprint()
