"""How far a policy's closed-loop states drift from the demonstrations, by decision index.

For every labelled DAgger rollout (``dagger``'s ``round_k/labels``: the round-(k-1) policy's own
states) the hand position (state entries 0-2, metres) at each decision is compared with the
nearest hand position of the same task's demonstrations; printed and written as JSON per
decision-index bin (median and 90th percentile, and the share of states farther than 5 cm).
It is the measurement behind a DAgger floor: states the demonstrations never visited.

Usage: ``.venv/bin/python scripts/dagger_drift.py DEMOS LABELS [LABELS ...] [--out FILE]``
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
from safetensors.torch import load_file

from fabrivla_rl.data import DemoDataset

BINS = ((0, 1), (1, 5), (5, 10), (10, 20), (20, 40), (40, 60))


def demo_hands(demos: str) -> dict[str, np.ndarray]:
    hands = defaultdict(list)
    for record, steps, _ in DemoDataset(demos).episodes():
        hands[record.task].append(np.asarray(steps["observation"]["state"][:, :3]))
    return {task: np.concatenate(v) for task, v in hands.items()}


def drift(demos: str, labels: list[str]) -> dict:
    hands = demo_hands(demos)
    by_bin = defaultdict(list)
    for root in labels:
        for path in sorted(Path(root).glob("*/*/labels.safetensors")):
            task = json.loads((path.parent / "episode.json").read_text())["task"]
            states = load_file(str(path))["state"].numpy()[:, :3]
            nearest = np.linalg.norm(states[:, None, :] - hands[task][None], axis=-1).min(axis=1)
            for i, d in enumerate(nearest):
                label = next(f"{a}-{b - 1}" for a, b in BINS if a <= i < b)
                by_bin[label].append(float(d))
    return {
        label: {
            "states": len(v),
            "median_m": float(np.median(v)),
            "p90_m": float(np.quantile(v, 0.9)),
            "beyond_5cm": float(np.mean(np.asarray(v) > 0.05)),
        }
        for label, v in by_bin.items()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demos")
    parser.add_argument("labels", nargs="+")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    table = drift(args.demos, args.labels)
    for label, row in table.items():
        print(
            f"decisions {label:>6}: {row['states']:4d} states, nearest demonstrated hand position "
            f"median {row['median_m'] * 100:.1f} cm, p90 {row['p90_m'] * 100:.1f} cm, "
            f"{row['beyond_5cm']:.0%} beyond 5 cm"
        )
    if args.out:
        Path(args.out).write_text(json.dumps(table, indent=2))


if __name__ == "__main__":
    main()
