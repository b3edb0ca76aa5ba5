"""Behaviour cloning of a TinyVLA on demonstration chunks: the second policy class's ``train``.

The same samples as FabriVLA's (:func:`~fabrivla_rl.policies.fabrivla.data.build_samples`:
frames, state, instruction, the next H actions), the same keyed batches (step ``s`` draws its
samples and its image augmentation from generators keyed by ``(seed, s)``, so a resumed run
trains on what an uninterrupted one would), the same optimiser schedule and logs. What differs
is the model and the loss: TinyVLA regresses the chunk directly (mean squared error in
min-max normalised units; steps past a demonstration's end hold its last action), it has no
sampler, so one query is one forward pass.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path

import torch
from tqdm.auto import tqdm

from fabrivla_rl.data.atomic import recover_checkpoint, replace_checkpoint
from fabrivla_rl.errors import DataError
from fabrivla_rl.faults import reach
from fabrivla_rl.policies.fabrivla import batches
from fabrivla_rl.policies.fabrivla.augmentation import Augmentation
from fabrivla_rl.policies.fabrivla.data import ChunkSamples
from fabrivla_rl.policies.fabrivla.processor import Normalizer
from fabrivla_rl.policies.fabrivla.train import (
    Launch,
    TrainConfig,
    _load_optimizer,
    _save_optimizer,
    learning_rate,
    plot_loss,
)
from fabrivla_rl.policies.fabrivla.train_logs import log_scalars, training_loggers
from fabrivla_rl.policies.tinyvla.adapter import stacked_frames
from fabrivla_rl.policies.tinyvla.checkpoint import TinyVLAConfig, build_policy, load_tinyvla, save_tinyvla

STATE = "train_state.json"


def fit_normalizers(cfg: TinyVLAConfig, samples: ChunkSamples) -> None:
    """Min-max statistics of the states and the (unpadded) actions, recorded in the config."""
    state = Normalizer(cfg.state_dim, cfg.state_dim).fit(samples.state)
    action = Normalizer(cfg.action_dim, cfg.action_dim).fit(samples.all_actions())
    cfg.state_low, cfg.state_high = state.low.tolist(), state.high.tolist()
    cfg.action_low, cfg.action_high = action.low.tolist(), action.high.tolist()


def _batch(policy, samples: ChunkSamples, index: torch.Tensor, augment: list | None) -> tuple:
    frames = samples.frames[index]
    if augment is not None:
        frames = Augmentation()(frames, augment)
    return stacked_frames(frames, policy.image_size), samples.state[index], samples.instructions(index)


def chunk_loss(policy, samples: ChunkSamples, index: torch.Tensor, augment: list | None = None) -> torch.Tensor:
    """Mean squared error of the predicted chunk in normalised units (padded steps hold the last action)."""
    images, state, instructions = _batch(policy, samples, index, augment)
    norm_state = policy.state_normalizer.normalize(state)
    from tensordict import NonTensorStack, TensorDict

    from fabrivla_rl import keys

    td = TensorDict(
        {
            keys.OBSERVATION_KEY: {"image": images, "state": norm_state},
            keys.INSTRUCTION_KEY: NonTensorStack(*instructions),
        },
        batch_size=[len(index)],
    )
    predicted = policy.vla(td).get(("vla_action", "chunk"))
    target = policy.action_normalizer.normalize(samples.actions[index])
    return torch.nn.functional.mse_loss(predicted, target)


def train_tinyvla(
    cfg: TinyVLAConfig,
    samples: ChunkSamples,
    out: str | Path,
    train: TrainConfig,
    *,
    resume: bool = False,
    progress: bool = True,
    launch: Launch | None = None,
) -> dict:
    """Train into ``out`` (``checkpoint/`` every ``checkpoint_every`` steps, ``loss.png``); the summary.

    Examples:
        >>> cfg = TinyVLAConfig(suite="libero-safety", cameras=("agentview",), action_dim=7, state_dim=8,
        ...                     chunk_size=16, n_exec=5)
        >>> report = train_tinyvla(cfg, samples, "runs/tinyvla", TrainConfig(steps=2000, lr=1e-3))
        >>> report["step"], report["final_loss_mean_last_50"] < report["first_loss"]
        (2000, True)
    """
    out = Path(out)
    ckpt = out / "checkpoint"
    if resume:
        recover_checkpoint(ckpt)
        if not (ckpt / STATE).exists():
            raise DataError(f"nothing to resume in {out}")
        policy, cfg = load_tinyvla(ckpt)
        summary = json.loads((ckpt / STATE).read_text())
        if summary["train_config"] != asdict(train) | {"steps": summary["train_config"]["steps"]}:
            raise DataError(f"{ckpt} was trained with other settings; train into a new output directory")
    else:
        fit_normalizers(cfg, samples)
        torch.manual_seed(train.seed)
        policy = build_policy(cfg)
        summary = {"losses": [], "step": 0, "seconds": 0.0}
    cfg.training = {"steps": train.steps, "augmentation": Augmentation().to_dict() if train.augment else None}
    summary["train_config"] = asdict(train)
    out.mkdir(parents=True, exist_ok=True)
    policy.vla.train()
    optimizer = torch.optim.AdamW(policy.vla.parameters(), lr=train.lr, weight_decay=train.weight_decay)
    if resume:
        _load_optimizer(optimizer, ckpt)
    loggers = training_loggers(out, (launch or Launch()).loggers, summary["step"] if resume else None)
    bar = tqdm(total=train.steps, initial=summary["step"], desc="train tinyvla", unit="step", disable=not progress)
    t0 = time.perf_counter() - summary["seconds"]
    while summary["step"] < train.steps:
        step, t_step = summary["step"], time.perf_counter()
        lr = learning_rate(train, step)
        for group in optimizer.param_groups:
            group["lr"] = lr
        index = batches.batch_indices(train.seed, step, len(samples), train.batch_size)
        augment = None
        if train.augment:
            augment = [batches.keyed_generator(train.seed, 2, step, j) for j in range(train.batch_size)]
        optimizer.zero_grad(set_to_none=True)
        loss = chunk_loss(policy, samples, index, augment)
        value = float(loss.detach())
        if not math.isfinite(value):
            raise DataError(f"training diverged at step {step} (loss {value})")
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.vla.parameters(), train.grad_clip)
        optimizer.step()
        summary["step"] += 1
        summary["losses"].append(value)
        rate = train.batch_size / max(time.perf_counter() - t_step, 1e-9)
        log_scalars(loggers, {"loss": value, "lr": lr, "samples_per_s": rate}, summary["step"])
        bar.update()
        bar.set_postfix(loss=f"{value:.4f}")
        if summary["step"] % train.checkpoint_every == 0 or summary["step"] == train.steps:
            summary["seconds"] = time.perf_counter() - t0
            _checkpoint(policy, cfg, optimizer, summary, ckpt)
    bar.close()
    policy.vla.eval()
    plot_loss(summary["losses"], out / "loss.png")
    losses = summary["losses"]
    return {k: v for k, v in summary.items() if k != "losses"} | {
        "first_loss": losses[0],
        "final_loss_mean_last_50": sum(losses[-50:]) / len(losses[-50:]),
        "samples": len(samples),
    }


def _checkpoint(policy, cfg: TinyVLAConfig, optimizer, summary: dict, ckpt: Path) -> None:
    """Write a complete checkpoint beside the old one, then swap it in (a kill leaves one of the two)."""

    def write(tmp: Path) -> None:
        save_tinyvla(policy, cfg, tmp)
        reach("checkpoint-half-written")
        _save_optimizer(optimizer, tmp)
        (tmp / STATE).write_text(json.dumps(summary))

    replace_checkpoint(ckpt, write)
