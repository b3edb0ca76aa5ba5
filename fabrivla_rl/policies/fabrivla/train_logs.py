"""Training logs through TorchRL's loggers: CSV always, TensorBoard and wandb where installed and asked for.

Scalars per optimiser step: ``loss``, ``lr``, ``samples_per_s``; after training, the held-out
executed-prefix MAE (``heldout_prefix_mae``, at the policy's N) at the last step. The CSV logger
writes ``OUT/logs/train/scalars/<name>.csv`` (``step,value`` lines, appended: a resumed run
goes on in the same files after dropping what was logged past its checkpoint, so each step
appears once).
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

from fabrivla_rl.errors import ConfigurationError

LOGGERS = ("csv", "tensorboard", "wandb")
EXPERIMENT = "train"


def check_loggers(kinds) -> None:
    """Refuse an unknown logger, or one whose package is not installed, before anything runs."""
    unknown = sorted(set(kinds) - set(LOGGERS))
    if unknown:
        raise ConfigurationError(
            f"unknown logger {', '.join(unknown)}; choose from {', '.join(LOGGERS)}", settings=("logger",)
        )
    for kind in set(kinds) - {"csv"}:
        if importlib.util.find_spec(kind) is None:
            raise ConfigurationError(
                f"the {kind} logger needs the {kind} package: pip install {kind}", settings=("logger",)
            )


def training_loggers(out: str | Path, kinds=("csv",), resumed_at: int | None = None) -> list:
    """TorchRL loggers under ``OUT/logs`` (CSV is always among them).

    None where TorchRL is not installed: training runs without the simulation stack (the GPU
    check's environment), and then ``train.json`` and ``loss.png`` are its record.
    ``resumed_at``: the checkpoint's step a resumed run goes on from; the CSV lines after it
    (steps the killed run logged but did not checkpoint, a torn last line) are dropped.
    """
    check_loggers(kinds)
    try:
        from torchrl.record.loggers import CSVLogger
    except ImportError:
        return []
    log_dir = Path(out) / "logs"
    if resumed_at is not None:
        drop_csv_steps_after(log_dir / EXPERIMENT / "scalars", resumed_at)
    loggers = [CSVLogger(EXPERIMENT, log_dir=str(log_dir))]
    for kind in ("tensorboard", "wandb"):
        if kind not in kinds:
            continue
        if kind == "tensorboard":
            from torchrl.record.loggers import TensorboardLogger

            loggers.append(TensorboardLogger(EXPERIMENT, log_dir=str(log_dir / "tensorboard")))
        else:
            from torchrl.record.loggers import WandbLogger

            loggers.append(WandbLogger(exp_name=EXPERIMENT, save_dir=str(log_dir / "wandb")))
    return loggers


def drop_csv_steps_after(scalars: Path, step: int) -> None:
    """Keep only the complete ``step,value`` lines up to ``step`` in each CSV scalar file."""
    for path in sorted(scalars.glob("*.csv")):
        lines = path.read_text().splitlines(keepends=True)
        kept = [line for line in lines if (logged := _csv_step(line)) is not None and logged <= step]
        if kept != lines:
            tmp = path.with_name(f".{path.name}.tmp")
            tmp.write_text("".join(kept))
            os.replace(tmp, path)


def _csv_step(line: str) -> int | None:
    """The step of a complete ``step,value`` line (``None``: torn or malformed)."""
    step, comma, value = line.rstrip("\n").partition(",")
    if not (line.endswith("\n") and comma and step.isdigit()):
        return None
    try:
        float(value)
    except ValueError:
        return None
    return int(step)


def log_scalars(loggers, scalars: dict, step: int) -> None:
    for logger in loggers:
        for name, value in scalars.items():
            logger.log_scalar(name, float(value), step=step)


def read_csv_scalars(out: str | Path, name: str) -> dict[int, float]:
    """One scalar's CSV log: step -> value (the last one written where a step repeats)."""
    path = Path(out) / "logs" / EXPERIMENT / "scalars" / f"{name}.csv"
    values = {}
    for line in path.read_text().splitlines():
        step, value = line.split(",")
        values[int(step)] = float(value)
    return values


def record_heldout(report: dict, policy_error: float, baseline_error: float, request, say) -> None:
    """The held-out prefix errors into the report, the training log and one printed line."""
    report["heldout_prefix_mae_policy"] = policy_error
    report["heldout_prefix_mae_mean_chunk"] = baseline_error
    log_scalars(
        training_loggers(request.out, request.launch.loggers), {"heldout_prefix_mae": policy_error}, report["step"]
    )
    say(
        f"held-out executed-prefix MAE (env units): policy {policy_error:.4f}, per-task mean chunk {baseline_error:.4f}"
    )
