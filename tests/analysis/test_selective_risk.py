"""Selective-risk curve and event-aligned windows (pure analysis functions, synthetic data)."""

import itertools

import numpy as np
import pytest

from fabrivla_rl.analysis.event_windows import Rollout, event_windows, window_score
from fabrivla_rl.analysis.selective_risk import area_under_risk, risk_at, selective_risk, selective_risk_curve


def test_retaining_everything_gives_the_failure_rate_and_ties_enter_together():
    g = np.random.default_rng(0)
    scores, failed = g.integers(0, 5, 60).astype(float), g.random(60) < 0.3
    retained, risk = selective_risk(scores, failed)
    assert retained[-1] == 1.0 and risk[-1] == pytest.approx(failed.mean())
    assert len(retained) == len(np.unique(scores))  # one point per tie group
    for value, fraction, r in zip(np.unique(scores), retained, risk):
        kept = scores <= value  # a tie group is retained whole
        assert fraction == pytest.approx(kept.mean()) and r == pytest.approx(failed[kept].mean())
    flat = selective_risk(np.ones(10), np.arange(10) < 3)
    assert flat[0].tolist() == [1.0] and flat[1].tolist() == [pytest.approx(0.3)]


def test_the_oracle_ordering_has_the_smallest_area():
    failed = np.array([True, False, True, False, False, True, False])
    order = np.arange(7) * 0.1  # distinct scores: tied ones would enter together
    oracle = area_under_risk(10 * failed + order, failed)  # every failure scored above every success
    areas = [area_under_risk(np.array(p, dtype=float), failed) for p in itertools.permutations(range(7))]
    assert oracle == pytest.approx(min(areas)) and oracle < np.mean(areas)
    assert area_under_risk(10 * ~failed + order, failed) == pytest.approx(max(areas))  # and the reverse the largest
    assert area_under_risk(failed.astype(float), failed) > oracle  # a tie group cannot be ordered inside


def test_the_curve_reads_as_a_step_function_and_its_band_is_binomial_at_full_retention():
    scores, failed = np.array([0.1, 0.2, 0.2, 0.7]), np.array([False, True, False, True])
    assert risk_at([0.25, 0.3, 0.75, 1.0], scores, failed).tolist() == [0.0, 0.5 / 1.5, 0.5 / 1.5, 0.5]
    g = np.random.default_rng(1)
    n, p = 200, 0.3
    failed = g.random(n) < p
    curve = selective_risk_curve(g.random(n), failed, n_boot=1000, seed=0)
    half = (curve["high"][-1] - curve["low"][-1]) / 2
    sd = np.sqrt(failed.mean() * (1 - failed.mean()) / n)
    assert half == pytest.approx(1.96 * sd, rel=0.2)  # the bootstrap of a proportion
    assert curve["prevalence"] == pytest.approx(failed.mean()) and curve["risk"][-1] == pytest.approx(failed.mean())


def _rollout(episode, configuration, radii, events=(), length=None, n=5):
    radii = np.asarray(radii, dtype=float)
    steps = np.arange(len(radii)) * n
    return Rollout(
        episode, configuration, length or len(radii) * n, steps, np.full(len(radii), n), radii, tuple(events)
    )


def test_event_windows_are_matched_in_time_and_configuration():
    # decisions cover [0,5), [5,10), ... ; an event at step 22 with a 10-step window [12, 22)
    event = _rollout(0, "a", [0.1, 0.2, 0.8, 0.9, 0.3, 5.0], events=(22,))
    control = _rollout(1, "a", [9.0, 0.1, 0.3, 0.4, 0.2, 7.0])  # spikes outside [12, 22) do not count
    early_event = _rollout(2, "a", [0.1] * 6, events=(20,))  # an event before 22 + 10: not a control
    ended = _rollout(3, "a", [0.1] * 4, length=20)  # no longer running at 22
    other = _rollout(4, "b", [0.1] * 6)  # another configuration
    out = event_windows([event, control, early_event, ended, other], window=10)
    first = out["events"][0]
    assert first["valid"] and first["score"] == 0.9  # decisions [10,15), [15,20), [20,25) overlap [12, 22)
    assert first["controls"] == [(1, 0.4)]
    second = out["events"][1]  # the event at 20 in episode 2; episode 0's event at 22 is within 20 + 10
    assert second["valid"] and [e for e, _ in second["controls"]] == [1, 3]
    assert out["valid_events"] == 2 and out["is_event"] == [True, False, True, False, False]
    assert window_score(control, 12, 22) == 0.4


def test_events_without_a_full_window_or_without_controls_are_not_used():
    out = event_windows([_rollout(0, "a", [0.5] * 4, events=(4,)), _rollout(1, "a", [0.5] * 4)], window=10)
    assert not out["events"][0]["valid"] and "no full 10-step window" in out["events"][0]["why"]
    alone = event_windows([_rollout(0, "a", [0.5] * 6, events=(25,)), _rollout(1, "b", [0.5] * 6)], window=10)
    assert not alone["events"][0]["valid"] and "no rollout of the same configuration" in alone["events"][0]["why"]
    assert alone["scores"] == [] and alone["valid_events"] == 0
    with pytest.raises(ValueError):
        event_windows([], window=0)
