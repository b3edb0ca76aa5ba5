"""The held-out-checked commit shared by both policy classes' exports.

An export is written to a staging directory first; with held-out demonstrations it is
committed only if its prefix error stays within the tolerance of the source's, so a lossy
cast never replaces a checkpoint silently.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from fabrivla_rl.data.atomic import commit_directory
from fabrivla_rl.errors import DataError


def commit_export(out: Path, write, source: Path, heldout, heldout_error, tolerance: float, result: dict, what: str):
    """Commit an export written by ``write(tmp)``; with ``heldout``, only if ``heldout_error`` (a
    checkpoint directory's held-out prefix error) moves by at most ``tolerance``; ``export.json`` beside it."""
    if heldout:
        before = heldout_error(source, heldout)
        staging = out.with_name(f".{out.name}.check")
        shutil.rmtree(staging, ignore_errors=True)
        commit_directory(staging, write)
        try:
            after = heldout_error(staging, heldout)
            if abs(after - before) > tolerance * before:
                raise DataError(
                    f"{what} changes the held-out prefix error by more than "
                    f"{tolerance:.0%} ({before:.4f} -> {after:.4f}); export in float32"
                )
            staging.rename(out)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        result |= {"mae_before": before, "mae_after": after}
    else:
        commit_directory(out, write)
    result["bytes"] = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    (out / "export.json").write_text(json.dumps(result | {"source": str(source)}, indent=2))
    return result
