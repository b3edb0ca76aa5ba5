"""Which device a command runs its models on, and the autocast that goes with it.

``--device`` defaults to CUDA when a GPU is visible, else the CPU; an unknown or
unavailable device is refused with one line rather than failing deep inside torch.
"""

from __future__ import annotations

import contextlib
import os

import torch

from fabrivla_rl.errors import ConfigurationError


def resolve_device(name: str | torch.device | None = None) -> torch.device:
    """``None`` or ``"auto"``: ``cuda`` when available, else ``cpu``; otherwise the named device, checked.

    Examples:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    if name is None or str(name) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as err:
        raise ConfigurationError(f"device {name!r} is not a torch device ({err})", settings=("device",)) from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigurationError(
                f"--device {name}: no CUDA GPU is visible to this process (torch {torch.__version__})"
            )
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigurationError(
                f"device {name}: only {torch.cuda.device_count()} CUDA device(s) visible", settings=("device",)
            )
    elif device.type not in ("cpu", "meta", "mps"):
        raise ConfigurationError(f"device {name}: use cpu, cuda or cuda:<index>", settings=("device",))
    return device


#: The device the commands run policies and scale heads on: set by ``--device``, inherited by
#: worker processes (local, per-env and Ray workers read the environment they start in).
DEVICE_ENV = "FABRIVLA_DEVICE"


def default_device() -> torch.device:
    """``$FABRIVLA_DEVICE`` if set (``--device`` sets it), else CUDA when available, else the CPU."""
    return resolve_device(os.environ.get(DEVICE_ENV) or None)


def use_device(name: str | None) -> None:
    """Make ``name`` (checked) the device of this process and of the workers it starts; ``None``: leave as is."""
    if name is not None:
        os.environ[DEVICE_ENV] = str(resolve_device(name))


def bf16_supported(device: torch.device) -> bool:
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return device.type == "cpu"


def autocast(device: torch.device, enabled: bool):
    """bf16 autocast on ``device``'s type (a no-op when disabled); refused where bf16 is unsupported."""
    if not enabled:
        return contextlib.nullcontext()
    if not bf16_supported(device):
        raise ConfigurationError(f"bf16 autocast is not supported on {device}")
    return torch.autocast(device.type, dtype=torch.bfloat16)


def move(batch: dict, device: torch.device, non_blocking: bool = False) -> dict:
    """Every tensor of ``batch`` on ``device`` (others unchanged)."""
    return {k: v.to(device, non_blocking=non_blocking) if torch.is_tensor(v) else v for k, v in batch.items()}
