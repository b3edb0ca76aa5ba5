"""Single-stage, end-to-end training from demonstration datasets (backbone and head jointly).

AdamW, gradient clipping, optional bf16 autocast, periodic checkpoints that can be
resumed (weights and optimiser state in safetensors, everything else in JSON), a
progress bar and a loss-curve PNG.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tqdm.auto import tqdm

from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.policies.fabrivla.checkpoint import load_policy, save_policy
from fabrivla_rl.policies.fabrivla.config import FabriVLAConfig
from fabrivla_rl.policies.fabrivla.data import ChunkSamples
from fabrivla_rl.policies.fabrivla.model import FabriVLA
from fabrivla_rl.policies.fabrivla.processor import PromptBuilder, preprocess_images


@dataclass
class TrainConfig:
    steps: int = 1500
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    bf16: bool = False
    checkpoint_every: int = 500
    seed: int = 0
    freeze_vision: bool = False
    freeze_text: bool = False
    freeze_head: bool = False
    warmup_steps: int = 100
    final_lr_fraction: float = 0.1  # cosine decay from lr to lr * this over the run

    def __post_init__(self):
        if self.steps < 1 or self.batch_size < 1:
            raise ConfigurationError("steps and batch size must be >= 1")


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """Linear warm-up, then cosine decay to ``final_lr_fraction * lr`` (a pure function of the step)."""
    import math

    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    floor = cfg.final_lr_fraction
    return cfg.lr * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress))))


def make_batch(model: FabriVLA, prompts: PromptBuilder, samples: ChunkSamples, index: torch.Tensor) -> dict:
    frames = samples.frames[index]  # (B, V, 3, h, w)
    pixels = preprocess_images(frames.flatten(0, 1), model.backbone.image_size)
    ids, mask = prompts(samples.instructions(index), views=frames.shape[1])
    return {
        "pixel_values": pixels,
        "input_ids": ids,
        "attention_mask": mask,
        "state": samples.state[index],
        "actions": samples.actions[index],
        "action_is_pad": samples.action_is_pad[index],
    }


def _freeze(model: FabriVLA, cfg: TrainConfig) -> None:
    backbone = model.backbone.model
    for flag, modules in (
        (cfg.freeze_vision, [backbone.vision_tower, backbone.multi_modal_projector]),
        (cfg.freeze_text, [backbone.language_model]),
        (cfg.freeze_head, [model.head, model.fusion]),
    ):
        for module in modules if flag else []:
            module.requires_grad_(False)


def _save_optimizer(optimizer: torch.optim.Optimizer, path: Path) -> None:
    from safetensors.torch import save_file

    state = optimizer.state_dict()
    tensors = {f"{i}.{k}": v.contiguous() for i, s in state["state"].items() for k, v in s.items()}
    save_file(tensors, str(path / "optimizer.safetensors"))
    (path / "optimizer.json").write_text(json.dumps(state["param_groups"]))


def _load_optimizer(optimizer: torch.optim.Optimizer, path: Path) -> None:
    from safetensors.torch import load_file

    tensors = load_file(str(path / "optimizer.safetensors"))
    state: dict[int, dict] = {}
    for name, value in tensors.items():
        i, key = name.split(".", 1)
        state.setdefault(int(i), {})[key] = value
    optimizer.load_state_dict({"state": state, "param_groups": json.loads((path / "optimizer.json").read_text())})


def plot_loss(losses: list[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(range(1, len(losses) + 1), losses, lw=0.8, alpha=0.5, label="step")
    window = max(1, len(losses) // 50)
    if len(losses) > window:
        smooth = torch.tensor(losses).unfold(0, window, 1).mean(1)
        ax.plot(range(window, len(losses) + 1), smooth.tolist(), lw=1.8, label=f"mean of {window}")
    ax.set_yscale("log")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("flow-matching loss (normalised units)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def train(
    config: FabriVLAConfig, samples: ChunkSamples, tokenizer, out: str | Path, cfg: TrainConfig,
    resume: bool = False, progress: bool = True,
) -> dict:  # fmt: skip
    """Train and checkpoint into ``out`` (``checkpoint/``, ``loss.png``); returns the training summary.

    The caller writes the run's record (:func:`fabrivla_rl.pipelines.training.train_policy`
    writes ``train.json`` once, with the held-out and closed-loop checks).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint"
    torch.manual_seed(cfg.seed)
    if resume and ckpt.exists():
        model = load_policy(ckpt, config)
        summary = json.loads((ckpt / "train_state.json").read_text())
        if summary["train_config"] != asdict(cfg) | {"steps": summary["train_config"]["steps"]}:
            raise DataError(f"{ckpt} was trained with other settings; start a new --out")
    else:
        if resume:
            raise DataError(f"nothing to resume in {out}")
        model = FabriVLA(config)
        model.action_norm.fit(samples.all_actions())
        model.state_norm.fit(samples.state)
        summary = {"losses": [], "step": 0, "seconds": 0.0}
    summary["train_config"] = asdict(cfg)
    _freeze(model, cfg)
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    generator = torch.Generator().manual_seed(cfg.seed)
    if resume and ckpt.exists():
        _load_optimizer(optimizer, ckpt)
        from safetensors.torch import load_file

        generator.set_state(load_file(str(ckpt / "rng.safetensors"))["state"])
    prompts = PromptBuilder(tokenizer, model.backbone.tokens_per_image, model.backbone.image_token_id)
    bar = tqdm(total=cfg.steps, initial=summary["step"], desc="train", unit="step", disable=not progress)
    t0 = time.perf_counter() - summary["seconds"]
    while summary["step"] < cfg.steps:
        index = torch.randint(len(samples), (cfg.batch_size,), generator=generator)
        batch = make_batch(model, prompts, samples, index)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
            loss = model.loss(batch, generator=generator)
        if not torch.isfinite(loss):
            raise DataError(f"training diverged at step {summary['step']} (loss {loss.item()})")
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(cfg, summary["step"])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        optimizer.step()
        summary["step"] += 1
        summary["losses"].append(loss.item())
        bar.update()
        bar.set_postfix(loss=f"{loss.item():.4f}")
        if summary["step"] % cfg.checkpoint_every == 0 or summary["step"] == cfg.steps:
            summary["seconds"] = time.perf_counter() - t0
            _checkpoint(model, optimizer, generator, summary, ckpt, tokenizer)
    bar.close()
    plot_loss(summary["losses"], out / "loss.png")
    report = {k: v for k, v in summary.items() if k != "losses"} | {
        "first_loss": summary["losses"][0],
        "final_loss_mean_last_50": sum(summary["losses"][-50:]) / len(summary["losses"][-50:]),
        "samples": len(samples),
    }
    return report


def _checkpoint(model, optimizer, generator, summary, ckpt: Path, tokenizer) -> None:
    """Write a complete checkpoint next to the old one, then swap it in."""
    tmp = ckpt.with_name(f".{ckpt.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    save_policy(model, tmp, extra={"step": summary["step"]})
    _save_optimizer(optimizer, tmp)
    from safetensors.torch import save_file

    save_file({"state": generator.get_state()}, str(tmp / "rng.safetensors"))
    tokenizer.save_pretrained(tmp / "tokenizer")
    (tmp / "train_state.json").write_text(json.dumps(summary))
    old = ckpt.with_name(f".{ckpt.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if ckpt.exists():
        os.replace(ckpt, old)
    os.replace(tmp, ckpt)
    shutil.rmtree(old, ignore_errors=True)
