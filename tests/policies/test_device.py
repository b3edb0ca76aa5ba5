"""Device-generic code: nothing a query or a training step creates falls back to the default device.

The model stays on the CPU while torch's *default* device is ``meta`` (``with
torch.device("meta")``): any tensor created without naming the model's device would be a
meta tensor and the query would fail or return meta tensors. On a GPU the same mistake
puts a CPU tensor next to CUDA ones; this catches it on a CPU-only machine.
"""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.policies.device import autocast, resolve_device
from fabrivla_rl.policies.fabrivla import FabriVLAPolicy
from fabrivla_rl.policies.fabrivla.batches import sample_noise
from fabrivla_rl.policies.fabrivla.train import make_batch
from fabrivla_rl.policies.jcac import JCACModule, ScaleHeadConfig, calibrate, make_head


def _observation(seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    image = torch.randint(0, 256, (2, 3, 28, 28), generator=g, dtype=torch.uint8)
    return TensorDict(
        {
            keys.IMAGE_KEY: TensorDict({"corner2": image}, [2]),
            keys.STATE_KEY: torch.rand(2, 4, generator=g),
            keys.INSTRUCTION_KEY: ["reach the goal", "press the button"],
            keys.NOISE_SEED_KEY: torch.tensor([11, 12]),
        },
        [2],
    )


def test_policy_and_jcac_query_create_everything_on_the_model_device(tiny_model, tokenizer):
    head_cfg = ScaleHeadConfig(kind="transformer", context_dim=tiny_model.config.width, state_dim=24, n_exec=3)
    torch.manual_seed(0)
    step = TensorDictSequential(
        FabriVLAPolicy(tiny_model, tokenizer),
        JCACModule(make_head(head_cfg), calibrate(torch.rand(20) + 1, 0.1, calibration_ids=range(20))),
    )
    reference = step(_observation(0))
    observation = _observation(0)
    with torch.device("meta"):
        checked = step(observation)
    for key in (keys.ACTION_KEY, keys.ACTION_CHUNK_KEY, keys.POLICY_CONTEXT_KEY, ("jcac", "radius")):
        assert checked[key].device.type == "cpu"
        assert torch.allclose(checked[key], reference[key], rtol=1e-6, atol=0), (
            key
        )  # JCAC: another fused kernel, round-off
    assert not torch.equal(reference[keys.ACTION_KEY][0], reference[keys.ACTION_KEY][1])


def test_a_training_step_creates_everything_on_the_model_device(tiny_model, prompts, tiny_samples):
    index = torch.arange(4)
    batch = make_batch(tiny_model, prompts, tiny_samples, index)
    noise = sample_noise(0, 0, range(4), (tiny_model.config.head.horizon, tiny_model.config.head.action_dim))
    reference = tiny_model(batch, noise=noise)
    with torch.device("meta"):  # the batch is built and the noise drawn inside: both must name their device
        batch = make_batch(tiny_model, prompts, tiny_samples, index)
        loss = tiny_model(batch, noise=sample_noise(0, 0, range(4), noise[0].shape[1:]))
        loss.backward()
    assert loss.device.type == "cpu" and torch.equal(loss, reference)
    assert tiny_model.head.blocks[0].gate.grad is not None


def test_devices_are_checked_in_one_line():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(None).type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ConfigurationError, match="not a torch device"):
        resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigurationError, match="no CUDA GPU"):
            resolve_device("cuda")
    with autocast(torch.device("cpu"), enabled=True):
        assert torch.mm(torch.ones(2, 2), torch.ones(2, 2)).dtype == torch.bfloat16
