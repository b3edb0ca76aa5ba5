"""The ``train`` command's settings, declared once: its options, config-file keys and defaults.

Light on purpose (the CLI builds its parser from it without loading torch). ``None`` means
"the preset's recipe" (:data:`~fabrivla_rl.policies.fabrivla.train.RECIPES`), so the recipe's
numbers live in one place; :meth:`TrainCommand.request` turns the settings into the library's
structured :class:`~fabrivla_rl.pipelines.training.TrainRequest`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fabrivla_rl.options import setting


@dataclass(frozen=True)
class TrainCommand:
    """``fabrivla-rl train`` as a request: one field per option.

    Examples:
        >>> TrainCommand(data="runs/demos/train", out="runs/policy", config="tiny", steps=200).request().train.steps
        200
    """

    data: str = field(metadata=setting("demonstration dataset (fabrivla-rl collect-demos)"))
    out: str = field(metadata=setting("run directory: checkpoint/, loss.png, train.json"))
    config: str = field(default="small", metadata=setting("FabriVLA preset: paper, small or tiny"))
    policy_class: str = field(
        default="fabrivla",
        metadata=setting(
            "the policy class trained: FabriVLA, or TorchRL's TinyVLA (its recipe: 4000 steps, batch 64, lr 1e-3)",
            choices=("fabrivla", "tinyvla"),
        ),
    )
    action_noise: float | None = field(
        default=None,
        metadata=setting(
            "TinyVLA only: seeded Gaussian noise (env units) on its executed prefix, so rollouts of one "
            "configuration differ (default 0.05; 0: deterministic)",
            metavar="STD",
        ),
    )
    tasks: str | None = field(default=None, metadata=setting("restrict to these tasks (default: all in the dataset)"))
    backbone: str | None = field(default=None, metadata=setting("local InternVL checkpoint directory (paper config)"))
    steps: int | None = field(
        default=None, metadata=setting("optimiser steps (default: the config's recipe; small 1500)")
    )
    batch_size: int | None = field(
        default=None,
        metadata=setting("global batch, whatever the number of processes (default: the recipe's; small 32)"),
    )
    lr: float | None = field(default=None, metadata=setting("peak learning rate (default: the recipe's; small 3e-4)"))
    bf16: bool = field(default=False, metadata=setting("bf16 autocast (the paper recipe's default)"))
    checkpoint_every: int | None = field(
        default=None, metadata=setting("steps between checkpoints (default: the recipe's)")
    )
    device: str | None = field(
        default=None,
        metadata=setting(
            "cpu, cuda or cuda:N (default: $FABRIVLA_DEVICE, else CUDA when available, else CPU; under "
            "torchrun each process takes the GPU of its local rank)"
        ),
    )
    accumulate: int = field(default=1, metadata=setting("micro-batches per optimiser step and process"))
    euler_steps: int | None = field(
        default=None,
        metadata=setting("N Euler steps the trained policy samples with (default: the config's, 50 / 10 for tiny)"),
    )
    data_workers: int = field(default=0, metadata=setting("DataLoader worker processes preparing batches"))
    logger: tuple[str, ...] | None = field(
        default=None,
        metadata=setting(
            "comma list of loggers beside the CSV log (OUT/logs): tensorboard, wandb (each needs its package)"
        ),
    )
    seed: int = field(default=0, metadata=setting("training seed"))
    action_source: str = field(
        default="executed", metadata=setting("executed or raw expert actions", choices=("executed", "raw"))
    )
    freeze_vision: bool = field(default=False, metadata=setting("keep the vision tower frozen"))
    freeze_text: bool = field(default=False, metadata=setting("keep the language model frozen"))
    freeze_head: bool = field(default=False, metadata=setting("keep the action head frozen"))
    padded_steps: str | None = field(
        default=None,
        metadata=setting(
            "chunk steps past a demonstration's end: trained on the held last action (default: the sampler "
            "integrates them) or skipped by the loss (checkpoints trained before)",
            choices=("hold", "masked"),
        ),
    )
    prediction: str | None = field(
        default=None,
        metadata=setting(
            "what the head outputs: the velocity (the paper, the presets' default) or the clean chunk "
            "â with v = (â − x)/(1 − t) (an exact restoring term: see docs/policies_v2.md); a fine-tune "
            "(--init-from) may switch a velocity head to it",
            choices=("velocity", "clean"),
        ),
    )
    clean_bound: float | None = field(
        default=None,
        metadata=setting(
            "with the clean output: bound the predicted chunk by B (â = B·tanh(out/B), B >= 1); also on a fine-tune",
            metavar="B",
        ),
    )
    labels: tuple[str, ...] | None = field(
        default=None,
        metadata=setting(
            "comma list of DAgger label directories (fabrivla-rl dagger's round_k/labels) to train on beside "
            "the demonstrations",
            metavar="DIRS",
        ),
    )
    no_augment: bool = field(
        default=False,
        metadata=setting(
            "no image augmentation (default on: random crop 0.95 + colour jitter, diffusion policy's recipe)"
        ),
    )
    resume: bool = field(default=False, metadata=setting("continue from OUT/checkpoint"))
    init_from: str | None = field(
        default=None,
        metadata=setting(
            "fine-tune this checkpoint (its config and normalisation statistics are kept)", metavar="CKPT"
        ),
    )
    heldout: str | None = field(default=None, metadata=setting("held-out demonstrations: report executed-prefix error"))
    eval_episodes: int = field(default=0, metadata=setting("closed-loop episodes per trained task"))

    def request(self):
        """The structured request :func:`~fabrivla_rl.pipelines.training.train_policy` takes."""
        from fabrivla_rl.pipelines.training import TrainRequest
        from fabrivla_rl.policies.fabrivla.train import Launch, recipe

        train = recipe(
            self.config if self.policy_class == "fabrivla" else self.policy_class,
            steps=self.steps,
            batch_size=self.batch_size,
            lr=self.lr,
            bf16=self.bf16 or None,
            checkpoint_every=self.checkpoint_every,
            seed=self.seed,
            freeze_vision=self.freeze_vision,
            freeze_text=self.freeze_text,
            freeze_head=self.freeze_head,
            padded_steps=self.padded_steps,
            augment=False if self.no_augment else None,
        )
        return TrainRequest(
            data=self.data,
            out=self.out,
            config=self.config,
            policy_class=self.policy_class,
            action_noise=self.action_noise,
            tasks=self.tasks,
            backbone=self.backbone,
            action_source=self.action_source,
            heldout=self.heldout,
            eval_episodes=self.eval_episodes,
            train=train,
            resume=self.resume,
            launch=Launch(
                device=self.device,
                accumulate=self.accumulate,
                data_workers=self.data_workers,
                loggers=("csv", *(self.logger or ())),
            ),
            euler_steps=self.euler_steps,
            init_from=self.init_from,
            prediction=self.prediction,
            clean_bound=self.clean_bound,
            labels=tuple(self.labels or ()),
        )
