import pytest
import torch

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.policies.fabrivla import FabriVLAPolicy, load_policy, preset, save_policy
from fabrivla_rl.policies.fabrivla.head import HeadBlock
from fabrivla_rl.policies.fabrivla.train import make_batch


def _batch(model, prompts, samples, n=4):
    """n samples spread over the whole dataset (different tasks, episodes and phases)."""
    return make_batch(model, prompts, samples, torch.linspace(0, len(samples) - 1, n).long())


def test_fused_context_equals_deep_only_at_init(tiny_model, prompts, tiny_samples):
    b = _batch(tiny_model, prompts, tiny_samples)
    deep, shallow = tiny_model.backbone(b["pixel_values"], b["input_ids"], b["attention_mask"])
    assert not torch.equal(deep, shallow)
    assert torch.equal(tiny_model.fusion(deep, shallow), deep)
    tiny_model.fusion.enabled = False
    assert torch.equal(tiny_model.fusion(deep, shallow), deep)


def test_gate_zero_block_is_the_block_without_self_attention():
    torch.manual_seed(0)
    block = HeadBlock(32, 2, 2)
    a, temb = torch.randn(3, 8, 32), torch.randn(3, 32)
    ctx = torch.randn(3, 5, 32)
    kv, mask = block.cross_attn.keys_values(ctx), torch.ones(3, 5, dtype=torch.bool)
    assert block.gate.item() == 0.0
    assert torch.equal(block(a, temb, kv, mask), block(a, temb, kv, mask, self_attention=False))
    with torch.no_grad():
        block.gate.fill_(0.5)
    assert not torch.allclose(block(a, temb, kv, mask), block(a, temb, kv, mask, self_attention=False))


def test_the_gated_sa_switch_removes_the_path_a_zero_gate_silences(tiny_model, prompts, tiny_samples):
    """Off: the blocks have no self-attention parameters, and the model computes what the full
    model computes with every gate at 0 (the other weights shared), for every input and t."""
    from fabrivla_rl.policies.fabrivla import FabriVLA

    config = preset("tiny")
    config.head.gated_self_attention = False
    ablated = FabriVLA(config)
    head_keys = [k for k in ablated.state_dict() if k.startswith("head.")]
    assert head_keys and not any("self_attn" in k or k.endswith(".gate") for k in head_keys)
    missing, unexpected = ablated.load_state_dict(tiny_model.state_dict(), strict=False)
    assert (
        not missing
        and unexpected
        and all(
            k.startswith("head.blocks.") and ("self_attn" in k or "norm_self" in k or k.endswith(".gate"))
            for k in unexpected
        )
    )
    with torch.no_grad():
        for blk in tiny_model.head.blocks:
            blk.gate.fill_(0.0)
    b = _batch(tiny_model, prompts, tiny_samples)
    noise = torch.rand(4, 8, 24, generator=torch.Generator().manual_seed(1)) * 2 - 1
    args = (b["pixel_values"], b["input_ids"], b["attention_mask"], b["state"])
    assert torch.allclose(
        tiny_model.sample(tiny_model.query(*args), noise), ablated.sample(ablated.query(*args), noise), atol=1e-6
    )
    assert torch.equal(
        ablated.sample(ablated.query(*args), noise, reference=True),
        ablated.sample(ablated.query(*args), noise, reference=True),
    )  # the reference loop runs too
    with torch.no_grad():
        tiny_model.head.blocks[0].gate.fill_(0.5)  # an open gate: the full model differs again
    assert not torch.allclose(
        tiny_model.sample(tiny_model.query(*args), noise), ablated.sample(ablated.query(*args), noise), atol=1e-4
    )


def test_one_step_on_real_data_moves_gates_and_fusion(tiny_model, prompts, tiny_samples):
    gates0 = [blk.gate.detach().clone() for blk in tiny_model.head.blocks]
    w0 = tiny_model.fusion.proj.weight.detach().clone()
    opt = torch.optim.AdamW(tiny_model.parameters(), lr=1e-3)
    loss = tiny_model.loss(_batch(tiny_model, prompts, tiny_samples, 8), generator=torch.Generator().manual_seed(0))
    loss.backward()
    for blk in tiny_model.head.blocks:
        assert blk.gate.grad is not None and blk.gate.grad.abs().item() > 0
    grad_w = tiny_model.fusion.proj.weight.grad
    assert grad_w[:, w0.shape[0] :].abs().sum() > 0, "the shallow half of W must receive gradient"
    opt.step()
    assert all(blk.gate.item() != g.item() for blk, g in zip(tiny_model.head.blocks, gates0))
    assert not torch.equal(tiny_model.fusion.proj.weight, w0)


def test_truncated_backbone_equals_raw_layers_of_the_full_model(tmp_path, tiny_model, prompts, tiny_samples):
    from transformers import InternVLModel

    from fabrivla_rl.policies.fabrivla.backbone import TruncatedBackbone, internvl_config

    full_cfg = preset("tiny")
    hf = internvl_config(full_cfg)
    hf.text_config.num_hidden_layers = 3
    torch.manual_seed(1)
    full = InternVLModel(hf).eval()
    full.save_pretrained(tmp_path / "ckpt")
    cfg = preset("tiny", kept_layers=2, shallow_layer=1, backbone_path=str(tmp_path / "ckpt"))
    truncated = TruncatedBackbone(cfg).eval()
    assert len(truncated.model.language_model.layers) == 2
    assert not any("lm_head" in n for n, _ in truncated.named_parameters())
    b = _batch(tiny_model, prompts, tiny_samples)
    with torch.no_grad():
        deep, shallow = truncated(b["pixel_values"], b["input_ids"], b["attention_mask"])
        ref = full(
            input_ids=b["input_ids"],
            pixel_values=b["pixel_values"],
            attention_mask=b["attention_mask"],
            output_hidden_states=True,
            use_cache=False,
        ).hidden_states
    # hidden_states[i] is the raw output of layer i for i < 3 (the last one would be normed)
    torch.testing.assert_close(shallow, ref[1], rtol=0, atol=1e-6)
    torch.testing.assert_close(deep, ref[2], rtol=0, atol=1e-6)


def test_save_load_is_bit_for_bit_and_refuses_mismatches(tmp_path, tiny_model, prompts, tiny_samples):
    b = _batch(tiny_model, prompts, tiny_samples)
    noise = torch.rand((4, 8, 24), generator=torch.Generator().manual_seed(3)) * 2 - 1

    def chunk(model):
        q = model.eval().query(b["pixel_values"], b["input_ids"], b["attention_mask"], b["state"])
        return model.sample(q, noise.clone())

    save_policy(tiny_model, tmp_path / "ckpt")
    assert {p.suffix for p in (tmp_path / "ckpt").iterdir()} == {".json", ".safetensors"}
    loaded = load_policy(tmp_path / "ckpt")
    assert torch.equal(chunk(tiny_model), chunk(loaded))
    with pytest.raises(DataError, match="another config"):
        load_policy(tmp_path / "ckpt", config=preset("tiny", fusion=False))
    (tmp_path / "ckpt" / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(DataError, match="corrupt checkpoint"):
        load_policy(tmp_path / "ckpt")
    with pytest.raises(DataError, match="not a FabriVLA checkpoint"):
        load_policy(tmp_path / "missing")


def test_euler_with_one_step_is_one_velocity_step_and_seeded(tiny_model, prompts, tiny_samples):
    b = _batch(tiny_model, prompts, tiny_samples)
    q = tiny_model.eval().query(b["pixel_values"], b["input_ids"], b["attention_mask"], b["state"])
    x0 = torch.rand((4, 8, 24), generator=torch.Generator().manual_seed(0)) * 2 - 1
    with torch.no_grad():
        v = tiny_model.head.velocity(x0, torch.zeros(4), q.cache, tiny_model._embodiment(4, "cpu"))
    one = tiny_model.sample(q, x0, steps=1, reference=True)
    assert torch.equal(one[..., :4], (x0 + v)[..., :4])
    assert torch.equal(one[..., 4:], torch.zeros_like(one[..., 4:]))  # padded dims follow (1 - t) ε to 0
    lean = tiny_model.sample(q, x0, steps=1)  # the default, lean sampler: the same step to float round-off
    torch.testing.assert_close(lean, one)
    assert torch.equal(lean[..., 4:], torch.zeros_like(lean[..., 4:]))
    assert torch.equal(tiny_model.sample(q, x0, steps=10), tiny_model.sample(q, x0.clone(), steps=10))
    # cached K, V give the same field as recomputing them
    torch.testing.assert_close(tiny_model.sample(q, x0, steps=5), tiny_model.sample(q, x0, steps=5, recompute_kv=True))


@pytest.mark.slow
def test_overfitting_a_small_batch_lowers_loss_tenfold_and_reproduces_chunks(tiny_model, prompts, tiny_samples):
    b = _batch(tiny_model, prompts, tiny_samples, 4)
    g = torch.Generator().manual_seed(0)

    def expected_loss():  # the flow-matching loss averaged over 50 fresh (ε, t) draws
        with torch.no_grad():
            return sum(tiny_model.loss(b, generator=g).item() for _ in range(50)) / 50

    first = expected_loss()
    opt = torch.optim.AdamW(tiny_model.parameters(), lr=1e-3, weight_decay=0.0)
    tiny_model.train()
    for _ in range(2000):  # ε and t are resampled at every step
        loss = tiny_model.loss(b, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    last = expected_loss()
    assert last * 10 <= first, (first, last)
    q = tiny_model.eval().query(b["pixel_values"], b["input_ids"], b["attention_mask"], b["state"])
    x0 = torch.rand((4, 8, 24), generator=torch.Generator().manual_seed(1)) * 2 - 1
    sampled = tiny_model.sample(q, x0, steps=50)[..., :4]
    target = tiny_model.action_norm.normalize(b["actions"])[..., :4]
    valid = ~b["action_is_pad"]
    err = (sampled - target).abs()[valid].mean().item()
    spread = (target - target[valid].mean(0)).abs()[valid].mean().item()  # error of one constant guess
    print(f"overfit: loss {first:.3f} -> {last:.3f}, sampled-chunk error {err:.3f}, constant guess {spread:.3f}")
    # tolerance, normalised units ([-1, 1] per dim): 0.2 mean absolute error, and at most
    # half of what the best constant guess scores on the same chunks
    assert err < 0.2 and err < spread / 2, (err, spread)


def test_policy_module_writes_the_documented_keys_with_seeded_noise(tiny_model, tokenizer):
    from fabrivla_rl.envs import make_decision_env

    policy = FabriVLAPolicy(tiny_model, tokenizer)
    env = make_decision_env("mt50", "reach-v3", n_exec=3, image_size=(28, 28))
    td = env.reset()
    td.set(keys.NOISE_SEED_KEY, torch.tensor([7]))
    out = policy(td.clone())
    assert out[keys.ACTION_CHUNK_KEY].shape == (8, 24)
    assert out[keys.ACTION_KEY].shape == (3, 4)
    assert torch.equal(out[keys.ACTION_KEY], out[keys.ACTION_CHUNK_KEY][:3, :4])
    assert out[keys.POLICY_CONTEXT_KEY].shape == (tiny_model.config.width,) and out[keys.POLICY_STATE_KEY].shape == (
        24,
    )
    assert torch.equal(policy(td.clone())[keys.ACTION_KEY], out[keys.ACTION_KEY])
    td.set(keys.NOISE_SEED_KEY, torch.tensor([8]))
    assert not torch.equal(policy(td.clone())[keys.ACTION_KEY], out[keys.ACTION_KEY])
    nxt = env.step(out)["next"]  # the prefix runs through the executor
    assert int(nxt[keys.EXECUTED_STEPS_KEY]) == 3


def test_configs_and_parameter_count(capsys):
    from fabrivla_rl.cli import main

    with pytest.raises(ConfigurationError):
        preset("huge")
    with pytest.raises(ConfigurationError):
        preset("tiny", shallow_layer=3)
    assert main(["params", "--config", "paper"]) == 0
    out = capsys.readouterr().out
    total = int(out.strip().splitlines()[-1].split()[1].replace(",", ""))
    assert 0.86e9 < total < 0.90e9  # the paper reports 0.88B


def test_every_shipped_robot_has_a_head_slot_and_an_unknown_one_is_refused_by_name():
    from fabrivla_rl.envs.suite import SUITES, get_suite
    from fabrivla_rl.policies.fabrivla.config import embodiment_slot, for_suite, register_embodiment

    slots = {name: embodiment_slot(get_suite(name).embodiment.name) for name in SUITES}
    assert slots["mt50"] == 0 and slots["d1t"] == 1 and slots["libero"] == slots["maniskill"] == 2
    assert for_suite(preset("tiny"), "d1t").embodiment == 1
    with pytest.raises(ConfigurationError, match="no embodiment slot for the robot 'hexapod'.*register_embodiment"):
        embodiment_slot("hexapod")
    with pytest.raises(ConfigurationError, match="slots 0..2"):
        register_embodiment("hexapod", 3)
