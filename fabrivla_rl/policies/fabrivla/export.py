"""A compact copy of a trained checkpoint: no optimiser or generator state, weights in bf16 or fp32.

A training checkpoint carries AdamW's two moments (twice the weights again) and the run's
generator state; a policy that studies reuse needs only ``config.json``,
``normalization.json``, the tokenizer and the weights. bf16 weights halve the file;
:func:`load_policy` casts them back to fp32 parameters. With held-out demonstrations the
export is checked: the prefix error at the policy's N must stay within 2 % (relative) of
the source's, or nothing is written.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import torch

from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.policies.export_commit import commit_export
from fabrivla_rl.policies.fabrivla.checkpoint import CONFIG, NORMS, WEIGHTS, load_policy

DTYPES = {"bfloat16": torch.bfloat16, "float32": torch.float32}
TOLERANCE = 0.02


def export_policy(checkpoint: str | Path, out: str | Path, dtype: str = "bfloat16", heldout: str | None = None) -> dict:
    """Write the compact copy of ``checkpoint`` to ``out``; returns its size and the held-out check.

    Examples:
        >>> export_policy("runs/d1t_policy/checkpoint", "artifacts/d1t_policy", heldout="runs/d1t_dev_demos")
    """
    from safetensors.torch import load_file, save_file

    source, out = Path(checkpoint), Path(out)
    if dtype not in DTYPES:
        raise ConfigurationError(f"dtype {dtype}: use one of {', '.join(DTYPES)}", settings=("dtype",))
    if out.exists():
        raise DataError(f"{out} exists; remove it or choose another directory")
    from fabrivla_rl.policies.tinyvla.checkpoint import is_tinyvla_checkpoint

    if is_tinyvla_checkpoint(source):  # the second policy class: its own files, the same check
        from fabrivla_rl.policies.tinyvla.evaluation import export_tinyvla

        return export_tinyvla(source, out, DTYPES[dtype], TOLERANCE, heldout)
    model = load_policy(source)  # refuses an incomplete or mismatched checkpoint
    state = load_file(str(source / WEIGHTS))
    # the normalisation statistics are buffers: keep them exact, cast only floating parameters
    buffers = {name for name, _ in model.named_buffers()}
    compact = {
        k: (v.to(DTYPES[dtype]) if v.is_floating_point() and k not in buffers else v).contiguous()
        for k, v in state.items()
    }

    def write(tmp: Path) -> None:
        tmp.mkdir(parents=True)
        save_file(compact, str(tmp / WEIGHTS), metadata={"format": "fabrivla-rl/1", "dtype": dtype})
        for name in (CONFIG, NORMS):
            shutil.copy2(source / name, tmp / name)
        if (source / "tokenizer").is_dir():
            shutil.copytree(source / "tokenizer", tmp / "tokenizer")

    return commit_export(
        out, write, source, heldout, _heldout_error, TOLERANCE, {"dtype": dtype}, f"the {dtype} export"
    )


def _heldout_error(checkpoint: Path, heldout: str) -> float:
    from fabrivla_rl.data import DemoDataset
    from fabrivla_rl.policies.fabrivla.data import build_samples
    from fabrivla_rl.policies.fabrivla.evaluation import policy_prefix_error
    from fabrivla_rl.policies.fabrivla.tokenizer import load_tokenizer

    model = load_policy(checkpoint)
    cfg = model.config
    samples = build_samples(DemoDataset(heldout), cfg.head.horizon, cfg.cameras, cfg.state_dim)
    return policy_prefix_error(model, load_tokenizer(checkpoint / "tokenizer"), samples)
