"""Single-stage, end-to-end training from demonstration datasets (backbone and head jointly).

AdamW, gradient clipping, optional bf16 autocast on the training device, data-parallel
processes under ``torchrun`` (DDP) with gradient accumulation and a global batch that
does not depend on either (:mod:`~fabrivla_rl.policies.fabrivla.batches`), periodic
rank-0 checkpoints that resume on any number of processes (weights and optimiser state
in safetensors, everything else in JSON), a progress bar and a loss-curve PNG.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tqdm.auto import tqdm

from fabrivla_rl.data.atomic import recover_checkpoint, replace_checkpoint
from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.faults import reach
from fabrivla_rl.policies.device import autocast, move, resolve_device
from fabrivla_rl.policies.fabrivla import batches
from fabrivla_rl.policies.fabrivla.augmentation import Augmentation
from fabrivla_rl.policies.fabrivla.checkpoint import load_policy, save_policy
from fabrivla_rl.policies.fabrivla.config import FabriVLAConfig
from fabrivla_rl.policies.fabrivla.data import ChunkSamples
from fabrivla_rl.policies.fabrivla.distributed import Processes
from fabrivla_rl.policies.fabrivla.model import PADDED_STEPS, FabriVLA, loss_weights
from fabrivla_rl.policies.fabrivla.processor import PromptBuilder
from fabrivla_rl.policies.fabrivla.train_logs import check_loggers, log_scalars, training_loggers
from fabrivla_rl.threads import applied, budget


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
    noise_scheme: str = "keyed"  # batches.SCHEMES; records without it trained "sequential"
    #: model.PADDED_STEPS: "hold" trains the steps past a demonstration's end on the held last action
    #: (the sampler integrates them, so the field must be trained there; docs/policies_v2.md); records
    #: without the field trained "masked"
    padded_steps: str = "hold"
    augment: bool = True  # the image augmentation of :mod:`~fabrivla_rl.policies.fabrivla.augmentation`

    def __post_init__(self):
        if self.steps < 1 or self.batch_size < 1:
            raise ConfigurationError("steps and batch size must be >= 1")
        if not (math.isfinite(self.lr) and self.lr > 0) or not (
            math.isfinite(self.weight_decay) and self.weight_decay >= 0
        ):
            raise ConfigurationError(
                f"the learning rate must be a positive number and the weight decay >= 0, got {self.lr}, {self.weight_decay}",
                settings=("lr",),
            )
        if self.noise_scheme not in batches.SCHEMES:
            raise ConfigurationError(f"noise scheme {self.noise_scheme!r}: use one of {', '.join(batches.SCHEMES)}")
        if self.padded_steps not in PADDED_STEPS:
            raise ConfigurationError(f"padded steps {self.padded_steps!r}: use one of {', '.join(PADDED_STEPS)}")


@dataclass(frozen=True)
class Launch:
    """How a run is executed: not part of its identity (a run resumes under another launch)."""

    device: str | None = None  # None: CUDA when available, else CPU
    accumulate: int = 1  # micro-batches per optimiser step and process
    data_workers: int = 0  # DataLoader worker processes preparing batches
    loggers: tuple[str, ...] = ("csv",)  # TorchRL loggers of the training scalars (fabrivla.train_logs)

    def __post_init__(self):
        if self.accumulate < 1 or self.data_workers < 0:
            raise ConfigurationError(
                "accumulate must be >= 1 and data_workers >= 0", settings=("accumulate", "data_workers")
            )
        check_loggers(self.loggers)


#: Training recipes per model preset: what ``fabrivla-rl train --config NAME`` uses unless told otherwise.
#: ``paper``: the paper states single-stage training of backbone and head from the public
#: InternVL3.5-1B checkpoint, mixed precision (bf16) for the joint backbone updates, five GPUs,
#: and 80k steps for the §5.4 ablations; its optimiser, learning rate and batch are in an
#: appendix this repository does not have, so those values are ours (marked in RECIPE_SOURCES).
RECIPES = {
    "paper": dict(steps=80_000, bf16=True, batch_size=64, lr=1e-4, warmup_steps=1000, checkpoint_every=2000),
    "small": dict(steps=1500, batch_size=32, lr=3e-4),
    "tiny": dict(steps=1500, batch_size=32, lr=3e-4),
    # ``--policy-class tinyvla`` (fabrivla_rl.policies.tinyvla.train): a small regressor, larger steps
    "tinyvla": dict(steps=4000, batch_size=64, lr=1e-3),
}
RECIPE_SOURCES = {
    "paper": {
        "steps": "paper (§5.4 ablations: 80k steps)",
        "bf16": "paper (mixed precision for joint backbone updates)",
        "batch_size": "ours (64 = 5 GPUs cannot split it evenly: use 4 or 8, or --accumulate)",
        "lr": "ours (AdamW 1e-4, the common fine-tuning rate for a 1B VLM)",
        "warmup_steps": "ours",
        "checkpoint_every": "ours",
        "optimiser": "ours (AdamW, weight decay 1e-4, clip 1.0, cosine to 10%)",
    },
}


#: What a training record without the field was trained with (a resume keeps it).
LEGACY_TRAIN_FIELDS = {"noise_scheme": "sequential", "padded_steps": "masked", "augment": False}


def recipe(config: str, **overrides) -> TrainConfig:
    """The preset's recipe with the given fields overridden (``None`` values are ignored)."""
    values = RECIPES.get(config, {}) | {k: v for k, v in overrides.items() if v is not None}
    return TrainConfig(**values)


def training_record(cfg: TrainConfig) -> dict:
    """What a checkpoint's ``config.json`` records of how it was trained (``training``)."""
    return {
        "padded_steps": cfg.padded_steps,
        "augmentation": Augmentation().to_dict() if cfg.augment else None,
        "steps": cfg.steps,
    }


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """Linear warm-up, then cosine decay to ``final_lr_fraction * lr`` (a pure function of the step)."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    floor = cfg.final_lr_fraction
    return cfg.lr * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress))))


def make_batch(model: FabriVLA, prompts: PromptBuilder, samples: ChunkSamples, index: torch.Tensor) -> dict:
    """The inputs of samples ``index``, on the model's device."""
    device = next(model.parameters()).device
    return move(
        batches.make_batch(samples, prompts, model.backbone.image_size, index, frame_crop=model.config.frame_crop),
        device,
    )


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
    config: FabriVLAConfig,
    samples: ChunkSamples,
    tokenizer,
    out: str | Path,
    cfg: TrainConfig,
    resume: bool = False,
    progress: bool = True,
    launch: Launch = Launch(),
    init: FabriVLA | None = None,
) -> dict:
    """Train and checkpoint into ``out`` (``checkpoint/``, ``loss.png``); returns the training summary.

    ``init``: start from this model's weights and normalisation statistics instead of a fresh
    model (a DAgger round fine-tunes the previous round's policy); a resume ignores it.

    Under ``torchrun`` every process calls this; rank 0 alone writes. The caller writes
    the run's record (:func:`fabrivla_rl.pipelines.training.train_policy` writes
    ``train.json`` once, with the held-out and closed-loop checks).
    """
    out = Path(out)
    procs = Processes.start(resolve_device(launch.device))
    device = procs.device
    ckpt = out / "checkpoint"
    torch.manual_seed(cfg.seed)
    if resume:
        recover_checkpoint(ckpt)
    if resume and ckpt.exists():
        model = load_policy(ckpt, config)
        summary = json.loads((ckpt / "train_state.json").read_text())
        saved = LEGACY_TRAIN_FIELDS | summary["train_config"]  # records before these fields
        cfg = TrainConfig(**(asdict(cfg) | {k: saved[k] for k in LEGACY_TRAIN_FIELDS}))
        if saved != asdict(cfg) | {"steps": saved["steps"]}:
            raise DataError(f"{ckpt} was trained with other settings; train into a new output directory")
    else:
        if resume:
            raise DataError(f"nothing to resume in {out}")
        if init is not None:
            model = FabriVLA(config)
            model.load_state_dict(init.state_dict())
        else:
            model = FabriVLA(config)
            model.action_norm.fit(samples.all_actions())
            model.state_norm.fit(samples.state)
        summary = {"losses": [], "step": 0, "seconds": 0.0}
    if cfg.noise_scheme == "sequential" and cfg.augment:
        raise ConfigurationError(
            "image augmentation needs the keyed noise scheme (no_augment for a sequential run)",
            settings=("no_augment",),
        )
    model.config.training = training_record(cfg)
    # inference sees the centre of the frame, the mean view of the training random crops (diffusion policy / UMI)
    model.config.frame_crop = Augmentation().crop if cfg.augment else 1.0
    if cfg.noise_scheme == "sequential" and (procs.world > 1 or launch.accumulate > 1):
        raise ConfigurationError(
            f"{ckpt} was trained with the sequential noise scheme, which runs in one process "
            "without accumulation; resume it that way or start a new --out"
        )
    summary["train_config"] = asdict(cfg)
    summary["launch"] = {
        "device": device.type,
        "processes": procs.world,
        "accumulate": launch.accumulate,
        "data_workers": launch.data_workers,
    }
    if procs.main:
        out.mkdir(parents=True, exist_ok=True)
    _freeze(model, cfg)
    model.to(device).train()
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    generator = torch.Generator().manual_seed(cfg.seed)
    if resume and ckpt.exists():
        _load_optimizer(optimizer, ckpt)
        from safetensors.torch import load_file

        generator.set_state(load_file(str(ckpt / "rng.safetensors"))["state"])
    prompts = PromptBuilder(tokenizer, model.backbone.tokens_per_image, model.backbone.image_token_id)
    net = model
    if procs.world > 1:  # unused parameters (the text tower's final norm, a disabled fusion) get no gradient
        net = torch.nn.parallel.DistributedDataParallel(model, find_unused_parameters=True)
    steps = _step_batches(model, prompts, samples, cfg, procs, launch, summary["step"], generator)
    bar = tqdm(
        total=cfg.steps, initial=summary["step"], desc="train", unit="step", disable=not (progress and procs.main)
    )
    resumed_at = summary["step"] if resume else None
    loggers = training_loggers(out, launch.loggers, resumed_at) if procs.main else []
    t0 = time.perf_counter() - summary["seconds"]
    threads = budget("train", data_workers=launch.data_workers)  # the cores the data workers leave
    summary["launch"]["threads"] = threads.record()
    with applied(threads):
        while summary["step"] < cfg.steps:
            t_step = time.perf_counter()
            lr = learning_rate(cfg, summary["step"])
            loss = _optimiser_step(net, optimizer, params, next(steps), cfg, procs, summary["step"])
            summary["step"] += 1
            rate = cfg.batch_size * launch.accumulate * procs.world / max(time.perf_counter() - t_step, 1e-9)
            log_scalars(loggers, {"loss": loss, "lr": lr, "samples_per_s": rate}, summary["step"])
            summary["losses"].append(loss)
            bar.update()
            bar.set_postfix(loss=f"{loss:.4f}")
            if summary["step"] % cfg.checkpoint_every == 0 or summary["step"] == cfg.steps:
                summary["seconds"] = time.perf_counter() - t0
                if procs.main:
                    _checkpoint(model, optimizer, generator, summary, ckpt, tokenizer)
                procs.barrier()
    bar.close()
    if procs.main:
        plot_loss(summary["losses"], out / "loss.png")
    procs.stop()
    report = {k: v for k, v in summary.items() if k != "losses"} | {
        "rank": procs.rank,
        "first_loss": summary["losses"][0],
        "final_loss_mean_last_50": sum(summary["losses"][-50:]) / len(summary["losses"][-50:]),
        "samples": len(samples),
    }
    return report


def _step_batches(model, prompts, samples, cfg: TrainConfig, procs: Processes, launch: Launch, first: int, generator):
    """An iterator over the steps from ``first``: each step's micro-batches ``[(inputs, noise)]`` on the CPU."""
    if cfg.noise_scheme == "sequential":  # one generator draws indices, then ε and t inside the loss

        def sequential():
            while True:
                index = torch.randint(len(samples), (cfg.batch_size,), generator=generator)
                yield [(batches.make_batch(samples, prompts, model.backbone.image_size, index), generator)]

        return sequential()
    dataset = batches.StepBatches(
        samples,
        prompts,
        model.backbone.image_size,
        seed=cfg.seed,
        batch=cfg.batch_size,
        horizon=model.config.head.horizon,
        width=model.config.head.action_dim,
        rank=procs.rank,
        world=procs.world,
        accumulate=launch.accumulate,
        augmentation=Augmentation() if cfg.augment else None,
    )
    loader = torch.utils.data.DataLoader(
        dataset,
        sampler=range(first, cfg.steps),
        batch_size=None,
        num_workers=launch.data_workers,
        pin_memory=procs.device.type == "cuda",
    )
    return iter(loader)


def _optimiser_step(net, optimizer, params, micro_batches, cfg: TrainConfig, procs: Processes, step: int) -> float:
    """One optimiser step over this process's micro-batches; returns the global batch's mean loss.

    Every micro-batch's summed loss is divided by the valid-element count of the whole
    global batch (and multiplied by the process count, which DDP's gradient averaging
    divides out), so the gradient is the same for any split of the batch.
    """
    device = procs.device
    valid_dims = net.module.config.valid_action_dims if procs.world > 1 else net.config.valid_action_dims
    count = (
        sum(loss_weights(inputs["action_is_pad"], cfg.padded_steps).sum() for inputs, _ in micro_batches).double()
        * valid_dims
    )
    count = procs.sum(count.to(device))
    for group in optimizer.param_groups:
        group["lr"] = learning_rate(cfg, step)
    optimizer.zero_grad(set_to_none=True)
    total = torch.zeros((), dtype=torch.float64, device=device)
    for i, (inputs, noise) in enumerate(micro_batches):
        inputs = move(inputs, device, non_blocking=True)
        kwargs = {"generator": noise} if isinstance(noise, torch.Generator) else {"noise": noise}
        last = i == len(micro_batches) - 1
        sync = contextlib.nullcontext() if last or procs.world == 1 else net.no_sync()
        with sync:
            with autocast(device, cfg.bf16):
                summed = net(inputs, reduction="sum", padded_steps=cfg.padded_steps, **kwargs)
            (summed * (procs.world / count)).float().backward()
        total += summed.detach().double()
    loss = float(procs.sum(total) / count)
    if not math.isfinite(loss):
        raise DataError(f"training diverged at step {step} (loss {loss})")
    torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
    optimizer.step()
    return loss


def _checkpoint(model, optimizer, generator, summary, ckpt: Path, tokenizer) -> None:
    """Write a complete checkpoint next to the old one, then swap it in (a kill leaves one of the two)."""
    from safetensors.torch import save_file

    def write(tmp: Path) -> None:
        save_policy(model, tmp, extra={"step": summary["step"]})
        reach("checkpoint-half-written")
        _save_optimizer(optimizer, tmp)
        save_file({"state": generator.get_state()}, str(tmp / "rng.safetensors"))
        tokenizer.save_pretrained(tmp / "tokenizer")
        (tmp / "train_state.json").write_text(json.dumps(summary))

    replace_checkpoint(ckpt, write)
