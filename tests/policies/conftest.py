import pytest
import torch

from fabrivla_rl.collectors import DemoConfig, DemoDataset, collect_demos
from fabrivla_rl.policies.fabrivla import FabriVLA, preset
from fabrivla_rl.policies.fabrivla.data import build_samples
from fabrivla_rl.policies.fabrivla.processor import PromptBuilder, word_tokenizer


@pytest.fixture(scope="session")
def demo_root(tmp_path_factory):
    """Real expert demonstrations, small frames: two tasks, two episodes each."""
    root = tmp_path_factory.mktemp("demos")
    collect_demos(
        DemoConfig(("reach-v3", "button-press-v3"), episodes=2, image_size=28, image_stride=2, workers=0),
        root,
        progress=False,
    )
    return root


@pytest.fixture(scope="session")
def tiny_samples(demo_root):
    cfg = preset("tiny")
    return build_samples(DemoDataset(demo_root), cfg.head.horizon, cfg.cameras, cfg.state_dim)


@pytest.fixture
def tiny_model(tiny_samples):
    torch.manual_seed(0)
    model = FabriVLA(preset("tiny"))
    model.action_norm.fit(tiny_samples.all_actions())
    model.state_norm.fit(tiny_samples.state)
    return model


@pytest.fixture(scope="session")
def tokenizer():
    return word_tokenizer(256)


@pytest.fixture
def prompts(tiny_model, tokenizer):
    return PromptBuilder(tokenizer, tiny_model.backbone.tokens_per_image, tiny_model.backbone.image_token_id)
