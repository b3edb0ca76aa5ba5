"""TorchRL's ``TinyVLA`` as this project's second policy class: adapter, checkpoint and training.

``adapter`` makes a ``TinyVLA`` read the canonical keys and write what JCAC reads;
``checkpoint`` saves and loads a trained one (``tinyvla.json`` + ``model.safetensors``), which
``--policy DIR`` recognises like a FabriVLA checkpoint; ``train`` fits one on demonstrations
(``fabrivla-rl train --policy-class tinyvla``).
"""

from fabrivla_rl.policies.loading import loaded_tinyvla
from fabrivla_rl.policies.tinyvla.adapter import TinyVLAPolicy
from fabrivla_rl.policies.tinyvla.checkpoint import (
    TinyVLAConfig,
    is_tinyvla_checkpoint,
    load_tinyvla,
    save_tinyvla,
)

__all__ = ["TinyVLAConfig", "TinyVLAPolicy", "is_tinyvla_checkpoint", "load_tinyvla", "loaded_tinyvla", "save_tinyvla"]
