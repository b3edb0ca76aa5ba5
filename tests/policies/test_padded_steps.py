"""The loss constrains the field on padded chunk steps (``padded_steps="hold"``).

Chunk steps past a demonstration's end are flagged ``action_is_pad``. Skipping them in the loss
("masked", what checkpoints were trained with before) leaves the velocity there unconstrained,
yet the sampler integrates every step of the chunk and the action encoder feeds those entries
back into the valid ones. "hold" trains them on the held last action. (On the D1-T policy this
alone did not stop the N-step divergence; the clean-chunk output did: docs/policies_v2.md.)
"""

import torch

from fabrivla_rl.policies.fabrivla.model import PADDED_STEPS, loss_weights
from fabrivla_rl.policies.fabrivla.processor import PromptBuilder
from fabrivla_rl.policies.fabrivla.train import LEGACY_TRAIN_FIELDS, TrainConfig, make_batch


def test_hold_counts_every_step_masked_only_the_valid_ones():
    pad = torch.tensor([[False, False, True, True]])
    assert loss_weights(pad, "hold").tolist() == [[True] * 4]
    assert loss_weights(pad, "masked").tolist() == [[True, True, False, False]]
    assert set(PADDED_STEPS) == {"hold", "masked"}
    # new runs use the fix; a training record without the field resumes as it was trained
    assert TrainConfig().padded_steps == "hold" and LEGACY_TRAIN_FIELDS["padded_steps"] == "masked"


def _padded_batch(model, tokenizer, samples):
    index = samples.action_is_pad.any(1).nonzero().flatten()[:8]
    assert len(index) == 8, "the fixture's demonstrations must end inside some chunks"
    prompts = PromptBuilder(tokenizer, model.backbone.tokens_per_image, model.backbone.image_token_id)
    return make_batch(model, prompts, samples, index)


def _noise(batch, seed):
    g = torch.Generator().manual_seed(seed)
    eps = torch.rand(batch["actions"].shape[0], batch["actions"].shape[1], 24, generator=g) * 2 - 1
    return eps, torch.rand(eps.shape[0], generator=g) * 0.8 + 0.1


def _velocity_errors(model, batch, noise):
    """Mean squared velocity error at the interpolant of ``noise``: on padded and on valid steps (valid dims)."""
    eps, t = noise
    a = model.action_norm.normalize(batch["actions"].float())
    x_t = (1 - t)[:, None, None] * eps + t[:, None, None] * a
    with torch.no_grad():
        q = model.query(batch["pixel_values"], batch["input_ids"], batch["attention_mask"], batch["state"])
        v = model.head.velocity(x_t, t, q.cache, model._embodiment(a.shape[0], a.device))
    err = (v - (a - eps)).pow(2)[..., : model.config.valid_action_dims].mean(-1)
    pad = batch["action_is_pad"]
    return float(err[pad].mean()), float(err[~pad].mean())


def _trained_errors(samples, tokenizer, padded_steps, steps=60):
    """Fit one fixed (ε, t) per sample (a target the model can memorise), then measure it there."""
    from fabrivla_rl.policies.fabrivla import FabriVLA, preset

    torch.manual_seed(0)
    model = FabriVLA(preset("tiny"))
    model.action_norm.fit(samples.all_actions())
    model.state_norm.fit(samples.state)
    batch = _padded_batch(model, tokenizer, samples)
    noise = _noise(batch, seed=1)
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)
    for _ in range(steps):
        optimizer.zero_grad()
        model.loss(batch, noise=noise, padded_steps=padded_steps).backward()
        optimizer.step()
    return _velocity_errors(model, batch, noise)


def test_only_hold_fits_the_velocity_on_padded_steps(tiny_samples, tokenizer):
    # the same initial model, batch and noise: only the rule for the padded steps differs
    (hold_pad, hold_valid), (masked_pad, masked_valid) = (
        _trained_errors(tiny_samples, tokenizer, rule) for rule in ("hold", "masked")
    )
    print(
        f"velocity MSE on padded / valid steps: hold {hold_pad:.4f} / {hold_valid:.4f}, "
        f"masked {masked_pad:.4f} / {masked_valid:.4f}"
    )
    assert max(hold_valid, masked_valid) < 0.1  # both fitted what their loss counts
    assert hold_pad < 0.1  # hold also fits the steps the sampler integrates past the end
    assert masked_pad > 3 * max(hold_pad, masked_valid)  # masked leaves them free: the defect the fix removes
