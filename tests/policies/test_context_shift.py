"""The context-shift diagnostic: exact conformal threshold, its finite-sample guarantee, and shift detection."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from fabrivla_rl.errors import CalibrationError
from fabrivla_rl.policies.context_shift import ContextShiftModule, ContextShiftMonitor, episode_means

E = 16


def contexts(g, n: int, shift: float = 0.0) -> np.ndarray:
    """Contexts around a common direction; ``shift`` moves them towards another one."""
    mean = np.zeros(E)
    mean[0] = 3.0
    x = mean + 0.5 * g.normal(size=(n, E))
    x[:, 1] += shift
    return x


def brute_force_scores(fit: np.ndarray, query: np.ndarray, k: int) -> np.ndarray:
    unit = lambda a: a / np.linalg.norm(a, axis=1, keepdims=True)  # noqa: E731
    distance = 1 - unit(query) @ unit(fit).T
    return np.sort(distance, axis=1)[:, :k].mean(axis=1)


@pytest.mark.parametrize("n, alpha, rank", [(99, 0.1, 90), (9, 0.3, 7), (250, 0.05, 239)])
def test_threshold_is_the_finite_sample_conformal_quantile(n, alpha, rank):
    g = np.random.default_rng(n)
    fit, cal = contexts(g, 300), contexts(g, n)
    monitor = ContextShiftMonitor(k=5).fit(fit)
    expected = np.sort(brute_force_scores(fit, cal, 5))
    assert rank == math.ceil((n + 1) * (1 - alpha))
    assert monitor.calibrate(cal, alpha) == pytest.approx(expected[rank - 1], rel=1e-9)
    assert np.allclose(monitor.score(cal), brute_force_scores(fit, cal, 5))


def test_exchangeable_decisions_exceed_the_threshold_at_rate_alpha_and_shifted_ones_more():
    """P(score > q̂) <= α, and >= α − 1/(n+1) for continuous scores; averaged over 200 draws."""
    g = np.random.default_rng(0)
    n, alpha, trials, m = 99, 0.1, 200, 50
    monitor = ContextShiftMonitor(k=5).fit(contexts(g, 400))
    rates, shifted_rates = [], []
    for _ in range(trials):
        monitor.calibrate(contexts(g, n), alpha)
        rates.append(monitor.flag(contexts(g, m))[1].mean())
        shifted_rates.append(monitor.flag(contexts(g, m, shift=2.0))[1].mean())
    # the rate of one draw is Beta-distributed around its mean; se of the mean of 200 draws
    se = math.sqrt(alpha * (1 - alpha) / (n + 2) / trials + alpha * (1 - alpha) / (m * trials))
    assert alpha - 1 / (n + 1) - 4 * se <= np.mean(rates) <= alpha + 4 * se
    assert np.mean(shifted_rates) > 0.5 > np.mean(rates)


def test_module_logs_scores_and_flags_without_touching_the_action():
    g = np.random.default_rng(1)
    monitor = ContextShiftMonitor(k=3).fit(contexts(g, 50))
    monitor.calibrate(contexts(g, 30), 0.2)
    query = np.concatenate([contexts(g, 2), contexts(g, 2, shift=10.0)])
    td = TensorDict({"policy_query": {"context": torch.from_numpy(query).float()}, "action": torch.zeros(4, 5, 4)}, [4])
    out = ContextShiftModule(monitor)(td.clone())
    assert torch.equal(out["action"], td["action"])
    assert out["context_shift", "flag"][2:].all() and out["context_shift", "score"].shape == (4,)


def test_bad_inputs_are_clear_errors(tmp_path):
    monitor = ContextShiftMonitor(k=5)
    with pytest.raises(CalibrationError, match="fit the monitor"):
        monitor.score(np.ones((2, E)))
    with pytest.raises(CalibrationError, match="fewer than k"):
        monitor.fit(np.ones((3, E)))
    monitor.fit(contexts(np.random.default_rng(2), 20))
    with pytest.raises(CalibrationError, match="width"):
        monitor.score(np.ones((2, E + 1)))
    with pytest.raises(CalibrationError, match="zero vector"):
        monitor.score(np.zeros((1, E)))
    with pytest.raises(CalibrationError, match="calibrate"):
        monitor.flag(np.ones((1, E)))
    monitor.calibrate(contexts(np.random.default_rng(3), 20), 0.1)
    monitor.save(tmp_path / "m")
    again = ContextShiftMonitor.load(tmp_path / "m")
    probe = contexts(np.random.default_rng(4), 5)
    assert again.threshold == monitor.threshold and np.allclose(again.score(probe), monitor.score(probe))
    assert episode_means(np.array([1.0, 3.0, 5.0]), ["a/1", "a/1", "b/2"]) == {"a/1": 2.0, "b/2": 5.0}
