"""Toy-suite demonstrations for every split and two tiny FabriVLA checkpoints trained for nothing
(randomly initialised, normalisers fitted): enough to drive the pipelines end to end in seconds."""

import pytest
import torch

from fabrivla_rl.collectors import DemoConfig, collect_demos
from fabrivla_rl.data import DemoDataset
from fabrivla_rl.policies.fabrivla import FabriVLA, preset, save_policy
from fabrivla_rl.policies.fabrivla.config import for_suite
from fabrivla_rl.policies.fabrivla.data import build_samples
from fabrivla_rl.policies.fabrivla.processor import word_tokenizer
from tests.toy_suite import REFERENCE, TASKS

SPLITS = {"scale_fit": 10, "dev": 4, "calibration": 8, "test": 4}


@pytest.fixture(scope="session")
def toy_demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("toy_demos")
    for split, episodes in SPLITS.items():
        collect_demos(
            DemoConfig(
                TASKS, suite=REFERENCE, split=split, episodes=episodes, image_size=28, image_stride=1, workers=0
            ),
            root / split,
            progress=False,
        )
    return {split: str(root / split) for split in SPLITS}


def _checkpoint(root, seed: int, demos) -> str:
    config = for_suite(preset("tiny"), REFERENCE)
    torch.set_num_threads(1)  # the same numbers whichever test asks first (a session fixture runs before it)
    torch.manual_seed(seed)
    model = FabriVLA(config)
    samples = build_samples(DemoDataset(demos["scale_fit"]), config.head.horizon, config.cameras, config.state_dim)
    model.action_norm.fit(samples.all_actions())
    model.state_norm.fit(samples.state)
    path = root / f"policy_{seed}"
    save_policy(model, path)
    word_tokenizer(256, REFERENCE).save_pretrained(path / "tokenizer")
    return str(path)


@pytest.fixture(scope="session")
def toy_checkpoints(tmp_path_factory, toy_demos):
    root = tmp_path_factory.mktemp("toy_policies")
    return _checkpoint(root, 0, toy_demos), _checkpoint(root, 1, toy_demos)
