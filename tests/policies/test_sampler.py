"""The lean Euler sampler computes what the reference loop over FlowHead.velocity computes."""

import pytest
import torch

from fabrivla_rl.policies.fabrivla import preset
from fabrivla_rl.policies.fabrivla.head import FlowHead, time_embedding
from fabrivla_rl.policies.fabrivla.sampler import EulerSampler


def random_head(name: str, seed: int = 0):
    cfg = preset(name)
    torch.manual_seed(seed)
    head = FlowHead(cfg.width, cfg.head).eval()
    with torch.no_grad():
        for block in head.blocks:
            block.gate.fill_(0.7)  # an open gate: the self-attention path counts
    return cfg, head


def random_cache(cfg, head, batch: int, tokens: int = 9):
    context = torch.randn(batch, tokens, cfg.width)
    mask = torch.ones(batch, tokens, dtype=torch.bool)
    mask[:, -2:] = False  # padding in the context
    state = torch.rand(batch, cfg.head.action_dim) * 2 - 1
    embodiment = torch.zeros(batch, dtype=torch.long)
    return head.prepare(context, mask, state, embodiment), embodiment


@pytest.mark.parametrize(
    "name, batch",
    [("tiny", 1), ("tiny", 4), ("small", 1), ("small", 8), pytest.param("paper", 1, marks=pytest.mark.slow)],
)
def test_one_velocity_agrees_with_the_reference_to_round_off(name, batch):
    cfg, head = random_head(name)
    with torch.no_grad():
        cache, embodiment = random_cache(cfg, head, batch)
        x = torch.rand(batch, cfg.head.horizon, cfg.head.action_dim) * 2 - 1
        t = torch.full((batch,), 0.38)
        reference = head.velocity(x, t, cache, embodiment)
        sampler = EulerSampler(head)
        base = head.position[None] + head.embodiment(embodiment)[:, None, :]
        temb = time_embedding(t[:1], cfg.width, cfg.head.time_scale)[:, None, :]
        fast = sampler.velocity(x, temb, base, cache, cache.mask[:, None, None, :])
    scale = reference.abs().max().item()
    assert scale > 0.01
    assert torch.allclose(fast, reference, rtol=1e-4, atol=1e-5 * max(1.0, scale))


def test_a_models_chunks_are_unchanged_and_weights_updated_in_place_are_seen(tiny_model):
    model = tiny_model.eval()
    with torch.no_grad():
        for block in model.head.blocks:
            block.gate.fill_(0.5)
    cfg = model.config
    cache, _ = random_cache(cfg, model.head, 3, tokens=6)
    from fabrivla_rl.policies.fabrivla.model import Query

    query = Query(cache=cache, pooled_context=torch.zeros(3, cfg.width), state=torch.zeros(3, cfg.head.action_dim))
    noise = torch.rand(3, cfg.head.horizon, cfg.head.action_dim, generator=torch.Generator().manual_seed(1)) * 2 - 1
    reference = model.sample(query, noise, reference=True)
    fast = model.sample(query, noise)
    assert torch.allclose(fast, reference, atol=1e-5) and not torch.equal(fast, noise)
    first = model.sampler()
    with torch.no_grad():  # an optimiser step changes weights in place: the fused copies follow
        model.head.blocks[0].self_attn.q.weight.mul_(1.5)
    assert model.sampler() is not first  # rebuilt from the new weights
    assert torch.allclose(model.sample(query, noise), model.sample(query, noise, reference=True), atol=1e-5)
    assert model.sampler() is model.sampler()  # and cached while nothing changes


def test_a_trained_checkpoints_chunks_are_unchanged_to_round_off(tiny_samples, tokenizer, tmp_path):
    from fabrivla_rl.policies.fabrivla import load_policy
    from fabrivla_rl.policies.fabrivla.processor import PromptBuilder
    from fabrivla_rl.policies.fabrivla.train import TrainConfig, make_batch, train

    train(
        preset("tiny"),
        tiny_samples,
        tokenizer,
        tmp_path,
        TrainConfig(steps=8, batch_size=4, warmup_steps=2),
        progress=False,
    )
    model = load_policy(tmp_path / "checkpoint")
    prompts = PromptBuilder(tokenizer, model.backbone.tokens_per_image, model.backbone.image_token_id)
    b = make_batch(model, prompts, tiny_samples, torch.arange(4))
    with torch.no_grad():
        query = model.query(b["pixel_values"], b["input_ids"], b["attention_mask"], b["state"])
    noise = torch.rand(4, 8, 24, generator=torch.Generator().manual_seed(3)) * 2 - 1
    reference = model.action_norm.denormalize(model.sample(query, noise, reference=True))
    lean = model.action_norm.denormalize(model.sample(query, noise))
    assert any(block.gate.item() != 0 for block in model.head.blocks)  # training opened the gates
    torch.testing.assert_close(lean, reference, rtol=1e-4, atol=1e-5)
