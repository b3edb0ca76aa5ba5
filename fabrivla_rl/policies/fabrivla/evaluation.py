"""Offline checks of a trained policy on held-out demonstrations (env action units)."""

from __future__ import annotations

import torch

from fabrivla_rl.policies.fabrivla.data import ChunkSamples
from fabrivla_rl.policies.fabrivla.model import FabriVLA
from fabrivla_rl.policies.fabrivla.processor import PromptBuilder
from fabrivla_rl.policies.fabrivla.train import make_batch


def _prefix_mask(samples: ChunkSamples, n_exec: int) -> torch.Tensor:
    return (~samples.action_is_pad[:, :n_exec]).float()[..., None]


def policy_prefix_error(model: FabriVLA, tokenizer, samples: ChunkSamples, seed: int = 0, batch: int = 64) -> float:
    """Mean |executed prefix − demonstrated next H_e actions| over valid elements."""
    errors, weights = policy_prefix_errors(model, tokenizer, samples, seed, batch)
    return float((errors * weights).sum() / weights.sum())


@torch.no_grad()
def policy_prefix_errors(
    model: FabriVLA, tokenizer, samples: ChunkSamples, seed: int = 0, batch: int = 64
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per sample: the mean |prefix error| over its valid elements, and how many there are.

    The noise of sample ``i`` depends only on ``seed`` and ``i``, so two models evaluated with
    one seed see the same noise on the same sample (the ablation study pairs them).
    """
    cfg = model.config
    model.eval()
    prompts = PromptBuilder(tokenizer, model.backbone.tokens_per_image, model.backbone.image_token_id)
    g = torch.Generator().manual_seed(seed)
    errors, weights = [], []  # per sample
    for start in range(0, len(samples), batch):
        index = torch.arange(start, min(start + batch, len(samples)))
        b = make_batch(model, prompts, samples, index)
        q = model.query(b["pixel_values"], b["input_ids"], b["attention_mask"], b["state"])
        # drawn on the CPU: the held-out error uses the same noise on every device
        noise = (torch.rand((len(index), cfg.head.horizon, cfg.head.action_dim), generator=g) * 2 - 1).to(
            b["state"].device
        )
        chunk = model.action_norm.denormalize(model.sample(q, noise))
        pred = chunk[:, : cfg.n_exec, : cfg.valid_action_dims]
        target = b["actions"][:, : cfg.n_exec]
        mask = (~b["action_is_pad"][:, : cfg.n_exec]).float()[..., None].expand_as(pred)
        count = mask.sum((1, 2))
        errors.append((((pred - target).abs() * mask).sum((1, 2)) / count.clamp_min(1)).cpu())
        weights.append(count.cpu())
    return torch.cat(errors), torch.cat(weights)


#: The Euler step counts ``train`` checks the held-out error at (N = 1 is the conditional mean, not a flow sample).
CURVE_STEPS = (1, 2, 5, 10, 20, 50)
#: A raw normalised chunk entry beyond this has left the training range [-1, 1] (the divergence signature).
RAW_LIMIT = 1.05


@torch.no_grad()
def steps_curve(
    model: FabriVLA, tokenizer, samples: ChunkSamples, steps=CURVE_STEPS, seed: int = 0, batch: int = 64
) -> dict[int, dict[str, float]]:
    """Per N: the held-out executed-prefix MAE (env units) and the fraction of the raw integrator
    output's normalised entries (all H steps × d valid dims, before any clamp) beyond ±``RAW_LIMIT``.

    One backbone pass per batch serves every N, and every N integrates the same noise.
    """
    cfg = model.config
    model.eval()
    prompts = PromptBuilder(tokenizer, model.backbone.tokens_per_image, model.backbone.image_token_id)
    g = torch.Generator().manual_seed(seed)
    err = {n: 0.0 for n in steps}
    beyond = {n: 0.0 for n in steps}
    weight, entries = 0.0, 0
    for start in range(0, len(samples), batch):
        index = torch.arange(start, min(start + batch, len(samples)))
        b = make_batch(model, prompts, samples, index)
        q = model.query(b["pixel_values"], b["input_ids"], b["attention_mask"], b["state"])
        noise = (torch.rand((len(index), cfg.head.horizon, cfg.head.action_dim), generator=g) * 2 - 1).to(
            b["state"].device
        )
        target = b["actions"][:, : cfg.n_exec]
        mask = (~b["action_is_pad"][:, : cfg.n_exec]).float()[..., None].expand_as(target)
        weight += float(mask.sum())
        entries += len(index) * cfg.head.horizon * cfg.valid_action_dims
        for n in steps:
            raw = model.sample(q, noise, steps=n)
            beyond[n] += float((raw[..., : cfg.valid_action_dims].abs() > RAW_LIMIT).sum())
            pred = model.action_norm.denormalize(raw)[:, : cfg.n_exec, : cfg.valid_action_dims]
            err[n] += float(((pred - target).abs() * mask).sum())
    return {n: {"prefix_mae": err[n] / max(weight, 1), "raw_beyond": beyond[n] / max(entries, 1)} for n in steps}


def curve_rises(curve: dict[int, dict[str, float]], at: int, tolerance: float = 0.10) -> bool:
    """Whether the error at N = ``at`` exceeds the best over N ≥ 5 by more than ``tolerance`` (relative)."""
    best = min(row["prefix_mae"] for n, row in curve.items() if n >= 5)
    return curve[at]["prefix_mae"] > (1 + tolerance) * best


def mean_chunk_baseline_error(train: ChunkSamples, test: ChunkSamples, n_exec: int) -> float:
    """The same error for a baseline that always predicts its task's mean training prefix."""
    err, weight = 0.0, 0.0
    for task in test.task_index.unique().tolist():
        tr = train.task_index == task
        te = test.task_index == task
        mask_tr = _prefix_mask(train, n_exec)[tr]
        mean = (train.actions[tr, :n_exec] * mask_tr).sum(0) / mask_tr.sum(0).clamp_min(1)
        mask_te = _prefix_mask(test, n_exec)[te].expand_as(test.actions[te, :n_exec])
        err += float(((test.actions[te, :n_exec] - mean).abs() * mask_te).sum())
        weight += float(mask_te.sum())
    return err / weight
