"""Training batches that do not depend on how many processes draw them.

The ``keyed`` scheme: step ``s`` of a run with seed ``seed`` trains on a global batch of
``B`` demonstration samples drawn from a generator keyed by ``(seed, s)``; sample ``j`` of
that batch gets its flow-matching noise ``(ε, t)`` from a generator keyed by
``(seed, s, j)``, and its image augmentation (when on) from another stream of the same key. Each of ``W`` processes takes its contiguous ``B / W`` slice of the
batch (the distributed sampler), split into ``K`` micro-batches for gradient accumulation.
The samples and the noise a step trains on are therefore the same for every ``W`` and
``K``, and a run resumes on any number of processes without random-generator state.
Everything is drawn on the CPU and moved, so the noise is bit-identical across device types.

The ``sequential`` scheme is the one checkpoints trained before it used (one generator
drawing indices, ε and t in turn, single process); resuming such a checkpoint keeps it.
"""

from __future__ import annotations

import numpy as np
import torch

from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.policies.fabrivla.augmentation import Augmentation
from fabrivla_rl.policies.fabrivla.data import ChunkSamples
from fabrivla_rl.policies.fabrivla.processor import PromptBuilder, preprocess_images

SCHEMES = ("keyed", "sequential")
_INDEX, _NOISE, _AUGMENT = 0, 1, 2  # stream tags keep the index, noise and augmentation generators apart


def keyed_generator(*key: int) -> torch.Generator:
    """A CPU generator whose seed is a hash of the integers ``key`` (``numpy.random.SeedSequence``)."""
    seed = int(np.random.SeedSequence([int(k) for k in key]).generate_state(1, dtype=np.uint64)[0])
    return torch.Generator().manual_seed(seed)


def batch_indices(seed: int, step: int, n_samples: int, batch: int) -> torch.Tensor:
    """The global batch of step ``step``: ``batch`` sample indices, with replacement."""
    return torch.randint(n_samples, (batch,), generator=keyed_generator(seed, _INDEX, step), device="cpu")


def sample_noise(seed: int, step: int, positions, shape: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """``(ε, t)`` for the global batch positions ``positions``: ε ~ U[-1,1]^{H×D}, t ~ Beta(2,2) per sample."""
    eps, t = [], []
    for j in positions:
        g = keyed_generator(seed, _NOISE, step, int(j))
        eps.append(torch.rand(shape, generator=g, device="cpu") * 2 - 1)
        t.append(torch.rand(3, generator=g, device="cpu").median())  # the median of three U(0,1) is Beta(2,2)
    return torch.stack(eps), torch.stack(t)


def make_batch(
    samples: ChunkSamples,
    prompts: PromptBuilder,
    image_size: int,
    index: torch.Tensor,
    augment: tuple[Augmentation, list[torch.Generator]] | None = None,
    frame_crop: float = 1.0,
) -> dict:
    """The model inputs of the samples ``index`` (on the CPU); ``augment``: an augmentation and
    one generator per sample, applied to the frames before resizing; without it, the policy's
    centre ``frame_crop`` (what it sees at inference)."""
    frames = samples.frames[index]  # (B, V, 3, h, w)
    if augment is not None:
        frames = augment[0](frames, augment[1])
    pixels = preprocess_images(frames.flatten(0, 1), image_size, crop=1.0 if augment is not None else frame_crop)
    ids, mask = prompts(samples.instructions(index), views=frames.shape[1])
    return {
        "pixel_values": pixels,
        "input_ids": ids,
        "attention_mask": mask,
        "state": samples.state[index],
        "actions": samples.actions[index],
        "action_is_pad": samples.action_is_pad[index],
    }


class StepBatches(torch.utils.data.Dataset):
    """Item ``s``: this process's micro-batches of step ``s`` under the keyed scheme.

    Each micro-batch is ``(inputs, (ε, t))``; built in ``DataLoader`` worker processes when
    asked, so image resizing and tokenisation overlap the device's work.

    Examples:
        >>> batches = StepBatches(samples, prompts, 112, seed=0, batch=32, horizon=16, width=24)
        >>> micro = batches[0]          # [(inputs, (eps, t))], one per accumulation step
    """

    def __init__(
        self,
        samples: ChunkSamples,
        prompts: PromptBuilder,
        image_size: int,
        *,
        seed: int,
        batch: int,
        horizon: int,
        width: int,
        rank: int = 0,
        world: int = 1,
        accumulate: int = 1,
        augmentation: Augmentation | None = None,
    ):
        if batch % (world * accumulate):
            raise ConfigurationError(
                f"the global batch {batch} must divide into {world} process(es) × {accumulate} accumulation step(s)"
            )
        self.samples, self.prompts, self.image_size = samples, prompts, image_size
        self.seed, self.batch, self.shape = seed, batch, (horizon, width)
        self.share = batch // world
        self.first = rank * self.share
        self.micro = self.share // accumulate
        self.augmentation = augmentation

    def __len__(self) -> int:  # steps are addressed by number; the sampler says which
        return 2**62

    def __getitem__(self, step: int):
        index = batch_indices(self.seed, step, len(self.samples), self.batch)
        out = []
        for start in range(self.first, self.first + self.share, self.micro):
            positions = range(start, start + self.micro)
            augment = None
            if self.augmentation is not None:
                augment = (self.augmentation, [keyed_generator(self.seed, _AUGMENT, step, j) for j in positions])
            inputs = make_batch(self.samples, self.prompts, self.image_size, index[start : start + self.micro], augment)
            out.append((inputs, sample_noise(self.seed, step, positions, self.shape)))
        return out
