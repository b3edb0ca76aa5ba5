"""The truncated InternVL3.5 backbone and the shallow-layer fusion (§3.1, §3.4).

Only the first M language-model layers are built (and loaded); the language-model head
is never built, because :class:`transformers.InternVLModel` has none. The two taps are
the raw outputs of layers m and M, before the language model's final norm, read with
forward hooks (transformers applies that norm to the last entry of ``hidden_states``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from fabrivla_rl.errors import DataError
from fabrivla_rl.policies.fabrivla.config import FabriVLAConfig


def internvl_config(config: FabriVLAConfig):
    """The HF ``InternVLConfig`` with the text tower cut to M layers."""
    from transformers import InternVLConfig

    hf = InternVLConfig(**config.backbone)
    hf.text_config.num_hidden_layers = config.kept_layers
    return hf


def tokens_per_image(hf_config) -> int:
    size = hf_config.vision_config.image_size
    patch = hf_config.vision_config.patch_size
    grid = (size[0] // patch[0]) * (size[1] // patch[1])
    return int(grid * hf_config.downsample_ratio**2)


class TruncatedBackbone(nn.Module):
    """InternVL's vision tower, projector and first M text layers; returns (C^(M), C^(m))."""

    def __init__(self, config: FabriVLAConfig):
        super().__init__()
        from transformers import InternVLModel

        if config.backbone_path:
            self.model = self._load_local(config)
        else:
            self.model = InternVLModel(internvl_config(config))
        hf = self.model.config
        self.image_size = int(hf.vision_config.image_size[0])
        self.tokens_per_image = tokens_per_image(hf)
        self.image_token_id = int(hf.image_token_id)
        layers = self.model.language_model.layers
        self._taps: dict[str, torch.Tensor] = {}
        layers[config.shallow_layer - 1].register_forward_hook(self._tap("shallow"))
        layers[config.kept_layers - 1].register_forward_hook(self._tap("deep"))

    @staticmethod
    def _load_local(config: FabriVLAConfig):
        from transformers import InternVLConfig, InternVLModel

        path = Path(config.backbone_path)
        if not (path / "config.json").exists():
            raise DataError(f"{path} is not a local InternVL checkpoint directory (no config.json)")
        hf = InternVLConfig.from_pretrained(path, local_files_only=True)
        full_depth = hf.text_config.num_hidden_layers
        if config.kept_layers > full_depth:
            raise DataError(f"cannot keep {config.kept_layers} layers of a {full_depth}-layer text tower")
        hf.text_config.num_hidden_layers = config.kept_layers  # the other layers are never loaded
        config.backbone = hf.to_dict()  # the policy checkpoint records what was really used
        return InternVLModel.from_pretrained(path, config=hf, local_files_only=True)

    def _tap(self, name: str):
        def hook(module, args, output):
            self._taps[name] = output[0] if isinstance(output, tuple) else output

        return hook

    def forward(
        self, pixel_values: torch.Tensor, input_ids: torch.Tensor, attention_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        self._taps.clear()
        self.model(input_ids=input_ids, pixel_values=pixel_values, attention_mask=attention_mask, use_cache=False)
        return self._taps.pop("deep"), self._taps.pop("shallow")


class ShallowFusion(nn.Module):
    """C = [C^(M) | C^(m)] W with W in R^{2e x e} initialised to [I | 0]: deep-only at init."""

    def __init__(self, width: int, enabled: bool = True):
        super().__init__()
        self.enabled = enabled
        self.proj = nn.Linear(2 * width, width, bias=False)
        with torch.no_grad():
            self.proj.weight.zero_()
            self.proj.weight[:, :width] = torch.eye(width)

    def forward(self, deep: torch.Tensor, shallow: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return deep
        return self.proj(torch.cat([deep, shallow], dim=-1))
