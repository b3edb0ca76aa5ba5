"""The clean-chunk parameterisation: v = (â − x) / (1 − t) restores every entry the integration drifts.

The committed D1-T policy trained with the paper's velocity output diverged with N (held-out
error 0.03 at N = 1, 0.40 at N = 50): its learned field has positive-eigenvalue directions, so an
error made early grows over the Euler steps. With the head predicting the clean chunk, the same
error in the network's output is multiplied by (λ − 1) / (1 − t) per unit time instead of λ.
"""

import torch

from fabrivla_rl.policies.fabrivla.parameterisation import CLEAN_LOSS_FLOOR, as_velocity


def _integrate(network, prediction: str, steps: int, x0: torch.Tensor) -> torch.Tensor:
    x = x0
    for i in range(steps):
        t = torch.full((x.shape[0],), i / steps)
        x = x + as_velocity(network(x, t), x, t, prediction) / steps
    return x


def test_an_unstable_network_error_grows_under_velocity_output_and_decays_under_clean_output():
    g = torch.Generator().manual_seed(0)
    target = torch.rand(256, 16, 7, generator=g) * 2 - 1  # the clean chunk a
    noise = torch.rand(256, 16, 7, generator=g) * 2 - 1  # ε
    lam = 3.0  # the network's error grows along x with a positive eigenvalue (the D1-T field: up to +5)

    def interpolant(t):
        return (1 - t)[:, None, None] * noise + t[:, None, None] * target

    # the exact output of each parameterisation on the interpolant, plus the same unstable error off it
    velocity_net = lambda x, t: (target - noise) + lam * (x - interpolant(t))  # noqa: E731
    clean_net = lambda x, t: target + 0.3 * (x - interpolant(t))  # noqa: E731
    kick = 0.05 * (torch.rand(noise.shape, generator=g) * 2 - 1)  # an early error of the network
    for steps in (5, 20, 50):
        v_end = _integrate(velocity_net, "velocity", steps, noise + kick)
        c_end = _integrate(clean_net, "clean", steps, noise + kick)
        start = kick.abs().mean()
        assert (v_end - target).abs().mean() > 5 * start  # grown about e^λ-fold
        assert (c_end - target).abs().mean() < 0.2 * start  # restored entry by entry


def test_the_clean_loss_is_the_velocity_loss_with_one_minus_t_floored():
    x = torch.zeros(3, 2, 1)
    out = torch.ones(3, 2, 1)
    t = torch.tensor([0.0, 0.5, 0.99])
    v = as_velocity(out, x, t, "clean", floor=CLEAN_LOSS_FLOOR)
    assert torch.allclose(v[:, 0, 0], torch.tensor([1.0, 2.0, 1 / CLEAN_LOSS_FLOOR]))
    assert torch.equal(as_velocity(out, x, t, "velocity"), out)


def test_lean_sampler_matches_the_reference_loop_for_clean_output():
    from fabrivla_rl.policies.fabrivla import FabriVLA, preset
    from fabrivla_rl.policies.fabrivla.model import Query

    torch.manual_seed(0)
    cfg = preset("tiny")
    cfg.head.prediction = "clean"
    model = FabriVLA(cfg).eval()
    ctx, mask = torch.randn(2, 5, cfg.width), torch.ones(2, 5, dtype=torch.bool)
    state = torch.zeros(2, 24)
    cache = model.head.prepare(ctx, mask, state, model._embodiment(2, "cpu"))
    query = Query(cache=cache, pooled_context=ctx.mean(1), state=state)
    noise = torch.rand(2, cfg.head.horizon, 24) * 2 - 1
    for steps in (1, 7):
        lean, reference = (
            model.sample(query, noise, steps=steps),
            model.sample(query, noise, steps=steps, reference=True),
        )
        torch.testing.assert_close(lean, reference, atol=1e-5, rtol=0)
        assert lean[..., 4:].abs().max() < 1e-6  # padded dims still end at 0


def test_a_bounded_clean_output_keeps_every_sampled_entry_within_the_bound():
    import pytest

    from fabrivla_rl.errors import ConfigurationError
    from fabrivla_rl.policies.fabrivla import FabriVLA, preset
    from fabrivla_rl.policies.fabrivla.model import Query

    torch.manual_seed(0)
    samples = {}
    for bound in (None, 1.05):
        cfg = preset("tiny")
        cfg.head.prediction, cfg.head.clean_bound = "clean", bound
        cfg.__post_init__()
        torch.manual_seed(0)
        model = FabriVLA(cfg).eval()
        with torch.no_grad():  # an output layer far too large: the unbounded chunk overshoots [-1, 1]
            for p in model.head.parameters():
                p.mul_(3.0)
        ctx, mask = torch.randn(4, 5, cfg.width), torch.ones(4, 5, dtype=torch.bool)
        state = torch.zeros(4, 24)
        cache = model.head.prepare(ctx, mask, state, model._embodiment(4, "cpu"))
        query = Query(cache=cache, pooled_context=ctx.mean(1), state=state)
        noise = torch.rand(4, cfg.head.horizon, 24) * 2 - 1
        lean = model.sample(query, noise, steps=10)
        torch.testing.assert_close(lean, model.sample(query, noise, steps=10, reference=True), atol=1e-3, rtol=1e-4)
        samples[bound] = lean[..., :4]
    assert samples[None].abs().max() > 1.05  # the test's premise: unbounded, the sample leaves the range
    assert samples[1.05].abs().max() <= 1.05
    cfg = preset("tiny")
    cfg.head.clean_bound = 1.05
    with pytest.raises(ConfigurationError, match="clean_bound"):
        cfg.__post_init__()  # the paper's velocity output has no clean chunk to bound
