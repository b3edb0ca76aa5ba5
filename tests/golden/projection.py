"""Canonical projections of a run buffer and a demo dataset, and their SHA-256 digests.

Written before the multi-suite refactor (storage schema 1) and kept byte-for-byte in what
it hashes, so that the same fixed plan must reproduce the same digests afterwards: per
(task name, seed, decision) the prefix, executed actions, observed state, step and
thumbnail bytes; per episode success and length. For a demo dataset: per (task, seed)
every stored step column and frame.
"""

from __future__ import annotations

import hashlib

import numpy as np

RUN_COLUMNS = ("prefix", "executed", "observed_state", "step")
DEMO_STEP_COLUMNS = (
    ("observation", "state"),
    ("privileged", "observation"),
    "raw_action",
    "action",
    "reward",
    "success",
    "terminated",
    "truncated",
    "step",
    "seed",
    "frame_index",
    "has_frame",
)


def _hash(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, str):
            h.update(part.encode())
        else:
            a = np.ascontiguousarray(np.asarray(part))
            h.update(str(a.dtype).encode() + str(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest()


def run_digests(episodes: list[dict]) -> dict[str, str]:
    """``episodes``: one dict per episode with ``task``, ``seed``, ``success``, ``length`` and ``table``
    (its decision TensorDict). Returns ``"task/seed" -> digest``."""
    out = {}
    for ep in episodes:
        table = ep["table"]
        parts = [f"{ep['task']}/{ep['seed']}/success={bool(ep['success'])}/length={int(ep['length'])}"]
        for d in range(len(table)):
            parts.append(f"decision={int(table['decision'][d])}")
            parts += [table[c][d].numpy() for c in RUN_COLUMNS]
            thumbs = table.get("thumbnail")
            parts += [thumbs[cam][d].numpy() for cam in sorted(thumbs.keys())]
        out[f"{ep['task']}/{ep['seed']}"] = _hash(*parts)
    return out


def demo_digests(episodes) -> dict[str, str]:
    """``episodes``: ``(task, seed, success, length, steps, frames)`` per kept episode."""
    out = {}
    for task, seed, success, length, steps, frames in episodes:
        parts = [f"{task}/{seed}/success={bool(success)}/length={int(length)}"]
        parts += [steps[c].numpy() for c in DEMO_STEP_COLUMNS]
        parts.append(frames["step"].numpy())
        parts += [frames["image", cam].numpy() for cam in sorted(frames["image"].keys())]
        out[f"{task}/{seed}"] = _hash(*parts)
    return out
