"""Feature statistics as LeRobot's ``meta/stats.json`` holds them (normalisers read them).

Per feature: ``min``, ``max``, ``mean``, ``std``, ``count`` and the quantiles ``q01``,
``q10``, ``q50``, ``q90``, ``q99`` (LeRobot's ``DEFAULT_QUANTILES`` in
``src/lerobot/datasets/compute_stats.py``), reduced over frames: a vector feature keeps its
shape, an image one is per channel, shape ``(3, 1, 1)``, in ``[0, 1]`` (pixels / 255).
Where LeRobot samples (and downscales) images and estimates quantiles from histograms, these
are exact over every frame: images through a 256-level histogram per channel.
"""

from __future__ import annotations

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


def _quantile_names() -> list[str]:
    return [f"q{round(q * 100):02d}" for q in QUANTILES]


def vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics of ``(N, *shape)`` values over the N frames (booleans count as 0/1).

    Examples:
        >>> s = vector_stats(np.array([[0.0, 2.0], [1.0, 4.0]], np.float32))
        >>> s["mean"].tolist(), s["count"].tolist()
        ([0.5, 3.0], [2])
    """
    data = np.asarray(values).astype(np.float64)
    out = {
        "min": data.min(axis=0),
        "max": data.max(axis=0),
        "mean": data.mean(axis=0),
        "std": data.std(axis=0),
        "count": np.array([len(data)]),
    }
    for name, q in zip(_quantile_names(), QUANTILES):
        out[name] = np.quantile(data, q, axis=0)
    return out


class ImageStats:
    """Running per-channel statistics of ``uint8 (3, H, W)`` frames, each with a weight (how many
    LeRobot frames show it: a stored frame repeats until the next one)."""

    def __init__(self):
        self.histogram = np.zeros((3, 256), np.int64)  # pixel counts per channel and level
        self.count = 0

    def add(self, frames: np.ndarray, weights: np.ndarray) -> None:
        """``frames``: ``(F, 3, H, W)`` uint8; ``weights``: ``(F,)`` frames each stands for."""
        for frame, weight in zip(frames, weights):
            if weight:
                for c in range(3):
                    self.histogram[c] += np.bincount(frame[c].reshape(-1), minlength=256) * int(weight)
        self.count += int(np.sum(weights))

    def result(self) -> dict[str, np.ndarray]:
        levels = np.arange(256, dtype=np.float64) / 255.0
        total = self.histogram.sum(axis=1)
        mean = (self.histogram * levels).sum(axis=1) / total
        var = (self.histogram * (levels[None] - mean[:, None]) ** 2).sum(axis=1) / total
        present = self.histogram > 0
        cdf = np.cumsum(self.histogram, axis=1) / total[:, None]
        out = {
            "min": levels[present.argmax(axis=1)],
            "max": levels[255 - present[:, ::-1].argmax(axis=1)],
            "mean": mean,
            "std": np.sqrt(var),
        }
        for name, q in zip(_quantile_names(), QUANTILES):
            out[name] = levels[(cdf >= q - 1e-12).argmax(axis=1)]
        out = {k: v.reshape(3, 1, 1) for k, v in out.items()}
        out["count"] = np.array([self.count])
        return out


def as_json(stats: dict[str, dict[str, np.ndarray]]) -> dict:
    """``stats.json``'s form: nested lists of plain numbers."""
    return {key: {name: np.asarray(v).tolist() for name, v in s.items()} for key, s in stats.items()}
