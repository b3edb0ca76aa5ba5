"""The time of a full regeneration, per step: one Markdown table from the results manifest.

A regeneration from nothing spans sessions here (demonstrations, training, calibration,
studies: hours on 2 cores), so its time is the sum of the steps' times, each taken when that
step last ran. A step run by ``fabrivla-rl reproduce`` records its wall time and machine in the
manifest; the others keep the time their docs or training records state, marked as such.

Usage:
    .venv/bin/python scripts/regeneration_times.py      # docs/reproduce.md pastes the table
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fabrivla_rl.reproduce import Manifest  # noqa: E402


def _minutes(seconds: float | None) -> str:
    return "unknown" if seconds is None else f"{seconds / 60:.1f}"


def table(manifest: Manifest) -> str:
    lines = ["| step | kind | minutes | timed by |", "|---|---|---|---|"]
    measured = stated = 0.0
    unknown = []
    for entry in manifest.order():
        if not entry.command:  # written by a script or by hand: not a regeneration step
            continue
        seconds, timed_as = manifest.expected(entry.name)
        timed = manifest.entries[timed_as] if timed_as else entry
        if seconds is None:
            unknown.append(entry.name)
        elif timed.machine:
            measured += seconds
        else:
            stated += seconds
        source = f"`reproduce` on {timed.machine}" if timed.machine else "its docs / training record"
        source += f", as `{timed_as}` (the same command)" if timed_as else ""
        lines.append(f"| `{entry.name}` | {entry.kind} | {_minutes(seconds)} | {source} |")
    lines.append(
        f"\n**Sum**: {(measured + stated) / 3600:.1f} h ({measured / 3600:.1f} h timed by `reproduce`, "
        f"{stated / 3600:.1f} h as stated); {len(unknown)} step(s) without a time "
        f"({', '.join(f'`{n}`' for n in unknown) or 'none'})."
    )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(table(Manifest.load(ROOT / "artifacts" / "manifest.json")))
