"""Offline checks of a trained TinyVLA on held-out demonstrations (env action units) and its compact export."""

from __future__ import annotations

import shutil
from pathlib import Path

import torch

from fabrivla_rl.policies.tinyvla.adapter import stacked_frames
from fabrivla_rl.policies.tinyvla.checkpoint import CONFIG, WEIGHTS, load_tinyvla


@torch.no_grad()
def tinyvla_prefix_error(policy, samples, batch: int = 256) -> float:
    """Mean |executed prefix − demonstrated next H_e actions| over valid elements (env units)."""
    total, count = 0.0, 0.0
    for start in range(0, len(samples), batch):
        index = torch.arange(start, min(start + batch, len(samples)))
        chunk, _ = policy.chunk(
            stacked_frames(samples.frames[index], policy.image_size), samples.state[index], samples.instructions(index)
        )
        pred, target = chunk[:, : policy.n_exec], samples.actions[index, : policy.n_exec]
        mask = (~samples.action_is_pad[index, : policy.n_exec]).float()[..., None].expand_as(pred)
        total += float(((pred - target).abs() * mask).sum())
        count += float(mask.sum())
    return total / max(count, 1.0)


def heldout_error(checkpoint: str | Path, heldout: str) -> float:
    """The executed-prefix error of a checkpoint on held-out demonstrations (without its action noise)."""
    from fabrivla_rl.data import DemoDataset
    from fabrivla_rl.policies.fabrivla.data import build_samples

    policy, cfg = load_tinyvla(checkpoint)
    samples = build_samples(DemoDataset(heldout), cfg.chunk_size, cfg.cameras, cfg.state_dim)
    return tinyvla_prefix_error(policy, samples)


def export_tinyvla(source: Path, out: Path, dtype, tolerance: float, heldout: str | None = None) -> dict:
    """The compact copy of a TinyVLA checkpoint (``tinyvla.json`` + weights in ``dtype``), checked like FabriVLA's."""
    from safetensors.torch import load_file, save_file

    load_tinyvla(source)  # refuses an incomplete checkpoint
    compact = {
        k: (v.to(dtype) if v.is_floating_point() else v).contiguous()
        for k, v in load_file(str(source / WEIGHTS)).items()
    }

    def write(tmp: Path) -> None:
        tmp.mkdir(parents=True)
        save_file(compact, str(tmp / WEIGHTS), metadata={"format": "fabrivla-rl/tinyvla/1"})
        shutil.copy2(source / CONFIG, tmp / CONFIG)

    from fabrivla_rl.policies.export_commit import commit_export

    result = {"dtype": str(dtype).removeprefix("torch."), "policy_class": "tinyvla"}
    return commit_export(out, write, source, heldout, heldout_error, tolerance, result, "the export")
