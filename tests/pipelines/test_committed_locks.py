"""Every committed study still verifies, and its lock's move to content fingerprints is checked.

A plan fingerprint hashes the settings that decide a result, never paths (what a path names is
locked by content: the policy's and the calibration's fingerprints, a monitor's digest), so moving
a study changes no lock. Locks declared under the first rule (paths included) move on their next
check; the studies that were moved so have all been re-declared (their old -> new table is in git
at 99d95a9), so every committed lock is under the content rule.
"""

import json
from dataclasses import replace
from pathlib import Path

import pytest

from fabrivla_rl.errors import DataError
from fabrivla_rl.studies.declared import CONTENT_RULE, check_lock, load_study_plan, path_fingerprint
from fabrivla_rl.studies.stress import StressPlan

ROOT = Path(__file__).resolve().parents[2]
LOCKS = sorted((ROOT / "artifacts").glob("*/lock.json"))


def test_there_are_committed_locks_and_none_carries_a_migration():
    assert LOCKS and not [p.parent.name for p in LOCKS if "migration" in json.loads(p.read_text())]


@pytest.mark.parametrize("lock", LOCKS, ids=lambda p: p.parent.name)
def test_the_committed_plan_fingerprints_to_its_lock(lock):
    record = json.loads(lock.read_text())
    assert record["rule"] == CONTENT_RULE
    assert load_study_plan(lock.parent / "plan.json").fingerprint() == record["fingerprints"]["plan"]


def _plan(tmp_path, **changes):
    return StressPlan(str(tmp_path / "study"), "policy", "jcac.json", conditions=("nominal", "delay@1"), **changes)


def test_a_lock_under_the_path_rule_moves_on_its_next_check_and_a_tampered_one_is_refused(tmp_path):
    plan = _plan(tmp_path)
    old = {"fingerprints": {"policy": "p", "calibration": "c", "plan": path_fingerprint(plan)}, "plan": plan.to_dict()}
    (tmp_path / "study").mkdir()
    path = tmp_path / "study" / "lock.json"
    path.write_text(json.dumps(old))
    said = []
    moved = check_lock(plan, {"policy": "p", "calibration": "c", "plan": plan.fingerprint()}, said.append)
    assert moved["rule"] == CONTENT_RULE and json.loads(path.read_text()) == moved and "content" in said[0]
    assert moved["migration"]["plan"] == {"from": path_fingerprint(plan), "to": plan.fingerprint()}
    path.write_text(json.dumps({**old, "fingerprints": {**old["fingerprints"], "plan": "0" * 16}}))
    with pytest.raises(DataError, match="does not verify"):
        check_lock(plan, {"policy": "p", "calibration": "c", "plan": plan.fingerprint()})


def test_paths_leave_the_fingerprint_and_settings_change_it(tmp_path):
    plan = _plan(tmp_path)
    assert replace(plan, out="elsewhere", policy="moved", jcac="moved.json").fingerprint() == plan.fingerprint()
    assert replace(plan, episodes=5).fingerprint() != plan.fingerprint()


def test_an_unset_horizon_leaves_the_fingerprint_and_a_set_one_changes_it():
    plan = load_study_plan(ROOT / "artifacts" / "stress_mt10_v3_mw312" / "plan.json")
    assert replace(plan, max_episode_steps=None).fingerprint() == plan.fingerprint()
    assert replace(plan, max_episode_steps=200).fingerprint() != plan.fingerprint()
