import math

import numpy as np
import pytest
import torch

from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.policies.jcac import (
    Decisions,
    JCACModule,
    ScaleHeadConfig,
    calibrate,
    fit_scale_head,
    joint_scores,
    load_head,
    make_head,
    save_head,
)
from fabrivla_rl.policies.jcac.heads import count_parameters


def test_parameter_counts_at_paper_dimensions():
    transformer = count_parameters(make_head(ScaleHeadConfig(kind="transformer")))
    mlp = count_parameters(make_head(ScaleHeadConfig(kind="mlp")))
    assert (transformer, mlp) == (565_636, 278_804)  # e=1024, H_e=5, d=4; the paper: ~0.58M, ~2x MLP
    assert 1.8 < transformer / mlp < 2.3
    assert count_parameters(make_head(ScaleHeadConfig(kind="global"))) == 0
    with pytest.raises(ConfigurationError):
        make_head(ScaleHeadConfig(kind="gp"))


@pytest.mark.parametrize("kind", ["transformer", "mlp"])
def test_sigma_respects_the_floor(kind):
    cfg = ScaleHeadConfig(kind=kind, context_dim=16, state_dim=8, sigma_min=0.05)
    head = make_head(cfg)
    with torch.no_grad():
        for p in head.parameters():
            p.mul_(50)  # push pre-activations far negative and positive
    sigma = head(torch.randn(64, 5, 4) * 10, torch.randn(64, 16) * 10, torch.randn(64, 8))
    assert sigma.shape == (64, 5, 4) and (sigma >= 0.05).all()


def _decisions(n, rng, dim=16):
    context = torch.tensor(rng.normal(size=(n, dim)), dtype=torch.float32)
    state = torch.tensor(rng.uniform(-1, 1, (n, 8)), dtype=torch.float32)
    prefix = torch.tensor(rng.uniform(-1, 1, (n, 5, 4)), dtype=torch.float32)
    true_scale = 0.02 + 0.3 * torch.sigmoid(2 * context[:, :1, None]) * torch.linspace(0.5, 1.5, 5)[None, :, None]
    true_scale = true_scale.expand(n, 5, 4).contiguous()
    noise = torch.tensor(rng.standard_t(4, (n, 5, 4)), dtype=torch.float32)
    return Decisions(prefix, prefix + true_scale * noise, context, state), true_scale


def test_fitted_heads_track_the_noise_scale_and_calibrate():
    rng = np.random.default_rng(0)
    fit, _ = _decisions(1500, rng)
    dev, _ = _decisions(300, rng)
    cal, _ = _decisions(500, rng)
    test, true_scale = _decisions(2000, rng)
    cfg = ScaleHeadConfig(kind="transformer", context_dim=16, state_dim=8, width=32, layers=1, heads=2)
    head, history = fit_scale_head(cfg, fit, dev, epochs=60, lr=3e-3, progress=False)
    assert history["dev"][-1] < history["dev"][0]
    with torch.no_grad():
        sigma = head(test.prefix, test.context, test.state)
    corr = np.corrcoef(sigma.flatten().numpy(), true_scale.flatten().numpy())[0, 1]
    assert corr > 0.8, corr
    with torch.no_grad():
        cal_sigma = head(cal.prefix, cal.context, cal.state)
    art = calibrate(joint_scores(cal.reference, cal.prefix, cal_sigma), 0.1, calibration_ids=range(500))
    covered = (joint_scores(test.reference, test.prefix, sigma) <= art.q_hat).double().mean().item()
    # one calibration draw: coverage ~ Beta(451, 50) (mean 0.900, sd 0.013) plus binomial test noise (sd 0.007)
    assert 0.9 - 4 * math.hypot(0.013, 0.007) <= covered <= 0.902 + 4 * math.hypot(0.013, 0.007), covered
    glob = calibrate(
        joint_scores(cal.reference, cal.prefix, torch.ones_like(cal_sigma)), 0.1, calibration_ids=range(500)
    )
    assert (art.q_hat * sigma).mean() < glob.q_hat  # conditioning buys tightness


def test_head_round_trip_and_jcac_module(tmp_path, tiny_model, tokenizer):
    from tensordict.nn import TensorDictSequential

    from fabrivla_rl import keys
    from fabrivla_rl.envs import make_decision_env
    from fabrivla_rl.policies.fabrivla import FabriVLAPolicy

    cfg = ScaleHeadConfig(kind="transformer", context_dim=tiny_model.config.width, state_dim=24, n_exec=3)
    head = make_head(cfg)
    save_head(head, cfg, tmp_path / "head")
    loaded, cfg2 = load_head(tmp_path / "head")
    assert cfg2 == cfg
    x = (torch.randn(2, 3, 4), torch.randn(2, cfg.context_dim), torch.randn(2, 24))
    assert torch.equal(head.eval()(*x), loaded(*x))
    (tmp_path / "head" / "head.safetensors").write_bytes(b"junk")
    with pytest.raises(DataError):
        load_head(tmp_path / "head")

    art = calibrate(torch.rand(20) + 1, 0.1, calibration_ids=range(20))
    step = TensorDictSequential(FabriVLAPolicy(tiny_model, tokenizer), JCACModule(head, art))
    env = make_decision_env("mt50", "reach-v3", n_exec=3, image_size=(28, 28))
    td = step(env.reset())
    radius = td["jcac", "radius"]
    assert radius.shape == (3, 4) and torch.allclose(radius, art.q_hat * td["jcac", "sigma"])
    assert td["jcac", "max_radius"] == radius.max() and torch.isclose(td["jcac", "mean_radius"], radius.mean())
    module = step[1]
    inside, score = module.contains(td, td[keys.ACTION_KEY] + 0.5 * radius)
    assert inside.item() and score.item() <= art.q_hat
    inside, _ = module.contains(td, td[keys.ACTION_KEY] + 1.01 * radius)
    assert not inside.item()


def test_standardised_heads_take_their_statistics_from_the_fit_split_and_round_trip(tmp_path):
    from fabrivla_rl.policies.jcac.fit import scale_nll

    g = torch.Generator().manual_seed(0)
    n, e = 1200, 16
    context = torch.randn(n, e, generator=g) * torch.logspace(-3, 3, e)  # entries of very different scales
    state, prefix = torch.randn(n, 4, generator=g), torch.randn(n, 5, 4, generator=g)
    scale = 0.05 + (context[:, -1:] > 0).float()[:, :, None] * torch.ones(n, 5, 4)  # set by the largest entry's sign
    reference = prefix + scale * torch.randn(n, 5, 4, generator=g)
    fit, dev = (
        Decisions(prefix[:1000], reference[:1000], context[:1000], state[:1000]),
        Decisions(prefix[1000:], reference[1000:], context[1000:], state[1000:]),
    )
    heads = {}
    for standardize in (True, False):
        cfg = ScaleHeadConfig(kind="mlp", context_dim=e, state_dim=4, mlp_hidden=32, standardize=standardize)
        heads[standardize], _ = fit_scale_head(cfg, fit, dev, epochs=100, lr=3e-3, progress=False)
    head = heads[True]
    assert torch.allclose(head.context_mean, context[:1000].mean(0))  # from the fit split only
    assert torch.allclose(head.context_std, context[:1000].std(0))
    save_head(head, head.cfg, tmp_path / "h")
    again, cfg = load_head(tmp_path / "h")
    with torch.no_grad():
        sigma = head(dev.prefix, dev.context, dev.state)
        assert cfg.standardize and torch.equal(again(dev.prefix, dev.context, dev.state), sigma)
        raw = heads[False](dev.prefix, dev.context, dev.state)
    wide = dev.context[:, -1] > 0
    assert sigma[wide].mean() > 3 * sigma[~wide].mean()  # it found the scale
    residual = dev.reference - dev.prefix
    assert scale_nll(sigma, residual) < scale_nll(raw, residual)  # and the unstandardised head did worse
