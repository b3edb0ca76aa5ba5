"""Fitting a scale head with the paper's Gaussian NLL, with early stopping on a dev split.

L_scale = 1/(H_e d) Σ_h Σ_j [ (A* − Â)² / (2σ²) + log σ ]. Only the fit and dev splits
are touched; calibration and test data never reach this module.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from tqdm.auto import tqdm

from fabrivla_rl.errors import CalibrationError, DataError
from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig, make_head


@dataclass
class Decisions:
    """Expert-state decisions: the frozen policy's prefix and query summaries, and the reference."""

    prefix: torch.Tensor  # (N, H_e, d) env units
    reference: torch.Tensor  # (N, H_e, d) env units
    context: torch.Tensor  # (N, e)
    state: torch.Tensor  # (N, D)

    def __len__(self) -> int:
        return self.prefix.shape[0]

    def subset(self, index: torch.Tensor) -> Decisions:
        return Decisions(self.prefix[index], self.reference[index], self.context[index], self.state[index])


def scale_nll(sigma: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
    return (residual.pow(2) / (2 * sigma.pow(2)) + sigma.log()).mean()


def fit_scale_head(
    cfg: ScaleHeadConfig,
    fit: Decisions,
    dev: Decisions,
    *,
    epochs: int = 200,
    lr: float = 1e-3,
    batch_size: int = 128,
    patience: int = 20,
    seed: int = 0,
    weight_decay: float = 1e-4,
    progress: bool = True,
) -> tuple[torch.nn.Module, dict]:
    """Minimise L_scale on ``fit``; keep the weights with the lowest ``dev`` NLL.

    Runs on :func:`~fabrivla_rl.policies.device.default_device` (``--device``); the head is
    returned on the CPU, where the calibration and the artifacts are made.
    """
    from fabrivla_rl.policies.device import default_device

    torch.manual_seed(seed)  # the initial weights too: a fit does not depend on what ran before it
    head = make_head(cfg)
    history = {"fit": [], "dev": []}
    if cfg.kind == "global":
        return head, history
    for name, d in (("fit", fit), ("dev", dev)):
        if len(d) == 0:
            raise CalibrationError(f"the {name} split is empty")
        if not all(torch.isfinite(t).all() for t in (d.prefix, d.reference, d.context, d.state)):
            raise CalibrationError(f"the {name} split contains NaN or infinite values")
    g = torch.Generator().manual_seed(seed)
    if hasattr(head, "set_statistics"):  # input standardisation, from the fit split only
        head.set_statistics(fit.prefix, fit.context, fit.state)
    device = default_device()
    head.to(device)
    fit, dev = (Decisions(*(t.to(device) for t in (d.prefix, d.reference, d.context, d.state))) for d in (fit, dev))
    opt = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=weight_decay)
    best, best_state, stale = float("inf"), None, 0
    bar = tqdm(range(epochs), desc=f"fit {cfg.kind} scale head", unit="epoch", disable=not progress)
    for _ in bar:
        head.train()
        for index in torch.randperm(len(fit), generator=g).split(batch_size):
            b = fit.subset(index)
            loss = scale_nll(head(b.prefix, b.context, b.state), b.reference - b.prefix)
            opt.zero_grad()
            loss.backward()
            opt.step()
        head.eval()
        with torch.no_grad():
            fit_loss = scale_nll(head(fit.prefix, fit.context, fit.state), fit.reference - fit.prefix).item()
            dev_loss = scale_nll(head(dev.prefix, dev.context, dev.state), dev.reference - dev.prefix).item()
        history["fit"].append(fit_loss)
        history["dev"].append(dev_loss)
        bar.set_postfix(dev_nll=f"{dev_loss:.4f}")
        if dev_loss < best - 1e-6:
            best, stale = dev_loss, 0
            best_state = {k: v.detach().clone() for k, v in head.state_dict().items()}
        else:
            stale += 1
            if stale >= patience:
                break
    head.load_state_dict(best_state)
    return head.cpu().eval(), history


def save_head(head: torch.nn.Module, cfg: ScaleHeadConfig, path: str | Path) -> None:
    from safetensors.torch import save_file

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    save_file(
        {k: v.contiguous() for k, v in head.state_dict().items()} or {"_empty": torch.zeros(0)},
        str(path / "head.safetensors"),
    )
    (path / "head.json").write_text(json.dumps(cfg.to_dict(), indent=2))


def load_head(path: str | Path) -> tuple[torch.nn.Module, ScaleHeadConfig]:
    from safetensors.torch import load_file

    path = Path(path)
    try:
        cfg = ScaleHeadConfig(**json.loads((path / "head.json").read_text()))
        state = load_file(str(path / "head.safetensors"))
    except Exception as err:  # missing files, bad JSON, corrupt tensors
        raise DataError(f"cannot load the scale head in {path}: {err}") from err
    state.pop("_empty", None)
    head = make_head(cfg)
    try:
        head.load_state_dict(state)
    except RuntimeError as err:
        raise DataError(f"scale head {path} does not match its config: {err}") from err
    return head.eval(), cfg
