"""Pre- and post-processing kept apart from the network (as LeRobot does).

* :class:`PromptBuilder`: images and instruction as one interleaved token sequence,
  ``<img><IMG_CONTEXT>*n</img>`` per camera view followed by the instruction.
* :func:`word_tokenizer`: the offline tokenizer of the small configs: a word-level
  vocabulary over a suite's instructions, built with the ``tokenizers`` library (no
  download). The ``paper`` config reads the tokenizer of its checkpoint directory.
* :func:`preprocess_images`: uint8 CHW frames -> normalised pixel values at the vision
  tower's resolution (ImageNet mean/std, as InternVL's image processor).
* :class:`Normalizer`: per-dimension min-max normalisation of actions and states to [-1, 1].
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from fabrivla_rl.envs.suite import DEFAULT_SUITE
from fabrivla_rl.errors import ConfigurationError, DataError

IMG_START, IMG_CONTEXT, IMG_END = "<img>", "<IMG_CONTEXT>", "</img>"
PAD, UNK = "<pad>", "<unk>"
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def word_tokenizer(vocab_size: int, corpus: Sequence[str] | str = DEFAULT_SUITE):
    """A fast word-level tokenizer whose ids 0..4 are pad, unk, <img>, <IMG_CONTEXT>, </img>.

    ``corpus``: the instructions to cover, or a suite reference whose instructions to use.
    """
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    if isinstance(corpus, str):
        from fabrivla_rl.envs.suite import get_suite

        corpus = list(get_suite(corpus).instructions.values())
    words = sorted({w for text in corpus for w in text.lower().replace(",", " ,").split()})
    specials = [PAD, UNK, IMG_START, IMG_CONTEXT, IMG_END]
    if len(specials) + len(words) > vocab_size:
        raise ConfigurationError(f"vocabulary of {len(specials) + len(words)} words exceeds vocab_size {vocab_size}")
    vocab = {tok: i for i, tok in enumerate(specials + words)}
    core = Tokenizer(models.WordLevel(vocab=vocab, unk_token=UNK))
    core.normalizer = normalizers.Lowercase()
    core.pre_tokenizer = pre_tokenizers.Whitespace()
    return PreTrainedTokenizerFast(tokenizer_object=core, pad_token=PAD, unk_token=UNK)


class PromptBuilder:
    """Token ids and attention mask for ``views`` images plus an instruction."""

    def __init__(self, tokenizer, tokens_per_image: int, image_token_id: int):
        self.tokenizer = tokenizer
        self.tokens_per_image = tokens_per_image
        ids = tokenizer.convert_tokens_to_ids([IMG_START, IMG_CONTEXT, IMG_END])
        if ids[1] != image_token_id or any(i is None or i == tokenizer.unk_token_id for i in ids):
            raise ConfigurationError(f"tokenizer maps {IMG_CONTEXT} to {ids[1]}, the backbone expects {image_token_id}")
        self.img_start, self.img_context, self.img_end = ids
        self.pad_id = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else 0
        self._text_ids: dict[str, list[int]] = {}  # instructions repeat at every decision

    def _ids(self, text: str) -> list[int]:
        if text not in self._text_ids:
            self._text_ids[text] = self.tokenizer(text, add_special_tokens=False)["input_ids"]
        return self._text_ids[text]

    def __call__(self, instructions: Sequence[str], views: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(input_ids, attention_mask)``, right-padded, on ``device`` (default: the CPU)."""
        image_part = ([self.img_start] + [self.img_context] * self.tokens_per_image + [self.img_end]) * views
        rows = [image_part + self._ids(text) for text in instructions]
        length = max(len(r) for r in rows)
        ids = torch.full((len(rows), length), self.pad_id, dtype=torch.long, device="cpu")
        mask = torch.zeros((len(rows), length), dtype=torch.long, device="cpu")
        for i, row in enumerate(rows):  # right padding: the causal LM never attends to it
            ids[i, : len(row)] = torch.tensor(row, device="cpu")
            mask[i, : len(row)] = 1
        return ids.to(device or "cpu"), mask.to(device or "cpu")


def preprocess_images(
    frames: torch.Tensor, size: int, mean=IMAGENET_MEAN, std=IMAGENET_STD, crop: float = 1.0
) -> torch.Tensor:
    """``(N, 3, h, w)`` uint8 -> ``(N, 3, size, size)`` float, resized (bilinear, antialiased) and normalised.

    ``crop < 1``: first the centre ``crop``-sided window, resized back (the policy's ``frame_crop``).
    """
    if frames.dtype != torch.uint8 or frames.ndim != 4 or frames.shape[1] != 3:
        raise DataError(f"expected uint8 frames of shape (N, 3, H, W), got {frames.dtype} {tuple(frames.shape)}")
    x = frames.float().div_(255.0)
    if crop < 1:
        from fabrivla_rl.policies.fabrivla.augmentation import crop_window

        half = torch.full((x.shape[0],), 0.5, device=x.device)
        x = crop_window(x, crop, half, half)
    if x.shape[-2:] != (size, size):
        x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    mean_t = torch.tensor(mean, device=x.device).view(1, 3, 1, 1)
    std_t = torch.tensor(std, device=x.device).view(1, 3, 1, 1)
    return (x - mean_t) / std_t


#: Dims whose values span less than this (env units) are normalised as constants (see :meth:`Normalizer.fit`).
MIN_RANGE = 1e-3


class Normalizer(torch.nn.Module):
    """Per-dimension min-max map of the ``d`` valid dims to [-1, 1]; padded dims stay 0.

    Statistics are buffers, so they are saved with the checkpoint.
    """

    def __init__(self, padded_dim: int, valid_dim: int):
        super().__init__()
        self.valid_dim = valid_dim
        self.register_buffer("low", -torch.ones(padded_dim))
        self.register_buffer("high", torch.ones(padded_dim))

    def fit(self, values: torch.Tensor) -> Normalizer:
        """Set the statistics from ``(..., d)`` values.

        A dim whose values span less than :data:`MIN_RANGE` gets that range around its
        midpoint instead of being stretched to [-1, 1]: min-max scaling would turn its
        round-off (e.g. a joint the expert's inverse kinematics leaves at 0 ± 1e-4) into an
        unpredictable full-range target, and the sampler's integration on that dim then
        corrupts the others through the action encoder. With ``MIN_RANGE`` its targets stay
        near 0 and a prediction error of ε moves it by only ε · MIN_RANGE / 2 in env units.
        """
        flat = values.reshape(-1, values.shape[-1]).double()
        if flat.shape[-1] != self.valid_dim or not torch.isfinite(flat).all():
            raise DataError(f"normaliser needs finite values with {self.valid_dim} dims, got {tuple(values.shape)}")
        low, high = flat.min(0).values, flat.max(0).values
        flat_dims = (high - low) < MIN_RANGE
        middle = (low + high) / 2
        low[flat_dims], high[flat_dims] = middle[flat_dims] - MIN_RANGE / 2, middle[flat_dims] + MIN_RANGE / 2
        self.low[: self.valid_dim] = low.float()
        self.high[: self.valid_dim] = high.float()
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., d)`` -> ``(..., D)`` in [-1, 1] on the valid dims, zero padding."""
        d = self.valid_dim
        out = x.new_zeros(*x.shape[:-1], self.low.shape[0])
        out[..., :d] = 2 * (x[..., :d] - self.low[:d]) / (self.high[:d] - self.low[:d]) - 1
        return out

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., D)`` -> ``(..., D)`` in env units (padded dims returned as they are)."""
        d = self.valid_dim
        out = x.clone()
        out[..., :d] = (x[..., :d] + 1) / 2 * (self.high[:d] - self.low[:d]) + self.low[:d]
        return out

    def state_dict_json(self) -> dict:
        return {"low": self.low.tolist(), "high": self.high.tolist(), "valid_dim": self.valid_dim}
