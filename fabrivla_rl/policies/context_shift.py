"""Context-shift diagnostic: how far a query's pooled context lies from the contexts JCAC was fit on.

JCAC's guarantee holds for decisions exchangeable with its calibration set. A decision whose
fused context is unlike every context of the fit split is a sign that it is not (a new
scene, a perturbation, a state the expert never visits). The score of a decision is the
mean cosine distance from its pooled context to its ``k`` nearest contexts in the fit split
(scikit-learn's exact neighbour search); the threshold is the finite-sample split-conformal
quantile of the calibration split's scores, so an exchangeable decision exceeds it with
probability at most α. Logging only: nothing here changes an action.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.errors import CalibrationError, DataError

SCORE_KEY = ("context_shift", "score")
FLAG_KEY = ("context_shift", "flag")


class ContextShiftMonitor:
    """Nearest-neighbour context distance with a conformal threshold.

    Examples:
        >>> g = np.random.default_rng(0)
        >>> monitor = ContextShiftMonitor(k=5).fit(g.normal(size=(200, 8)))
        >>> threshold = monitor.calibrate(g.normal(size=(99, 8)), alpha=0.1)
        >>> scores, flags = monitor.flag(g.normal(size=(10, 8)) + 3.0)  # a shifted batch
        >>> flags.shape
        (10,)
    """

    def __init__(self, k: int = 5):
        if k < 1:
            raise CalibrationError(f"k must be >= 1, got {k}")
        self.k = k
        self.fit_contexts: np.ndarray | None = None
        self.threshold: float | None = None
        self.alpha: float | None = None
        self._index = None

    def fit(self, contexts) -> ContextShiftMonitor:
        """Index the fit split's contexts ``(N, e)``."""
        from sklearn.neighbors import NearestNeighbors

        x = _matrix(contexts, "fit contexts")
        if len(x) < self.k:
            raise CalibrationError(f"{len(x)} fit contexts are fewer than k={self.k}")
        self.fit_contexts = x
        self._index = NearestNeighbors(n_neighbors=self.k, metric="cosine", algorithm="brute").fit(x)
        return self

    def score(self, contexts) -> np.ndarray:
        """Mean cosine distance of each context to its ``k`` nearest fit contexts, ``(M,)``."""
        if self._index is None:
            raise CalibrationError("fit the monitor on the fit split's contexts first")
        x = _matrix(contexts, "contexts")
        if x.shape[1] != self.fit_contexts.shape[1]:
            raise CalibrationError(f"contexts have width {x.shape[1]}, the fit split {self.fit_contexts.shape[1]}")
        distances, _ = self._index.kneighbors(x)
        return distances.mean(axis=1)

    def calibrate(self, contexts, alpha: float = 0.1) -> float:
        """Set the threshold to the ⌈(n+1)(1−α)⌉-th smallest calibration score; return it."""
        from fabrivla_rl.policies.jcac.conformal import conformal_rank

        scores = np.sort(self.score(contexts))
        self.threshold = float(scores[conformal_rank(len(scores), alpha) - 1])
        self.alpha = float(alpha)
        return self.threshold

    def flag(self, contexts) -> tuple[np.ndarray, np.ndarray]:
        """``(scores, above_threshold)`` per context."""
        if self.threshold is None:
            raise CalibrationError("calibrate the monitor's threshold first")
        scores = self.score(contexts)
        return scores, scores > self.threshold

    def save(self, path: str | Path) -> None:
        from safetensors.numpy import save_file

        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        # float32 on disk (half the size; distances change by round-off only)
        save_file({"fit_contexts": self.fit_contexts.astype(np.float32)}, str(path / "fit_contexts.safetensors"))
        meta = {
            "k": self.k,
            "threshold": self.threshold,
            "alpha": self.alpha,
            "metric": "cosine",
            "n_fit": len(self.fit_contexts),
        }
        (path / "monitor.json").write_text(json.dumps(meta, indent=2))

    @classmethod
    def load(cls, path: str | Path) -> ContextShiftMonitor:
        from safetensors.numpy import load_file

        path = Path(path)
        try:
            meta = json.loads((path / "monitor.json").read_text())
            contexts = load_file(str(path / "fit_contexts.safetensors"))["fit_contexts"]
        except Exception as err:
            raise DataError(f"cannot load the context-shift monitor in {path}: {err}") from err
        monitor = cls(meta["k"]).fit(contexts)
        monitor.threshold, monitor.alpha = meta["threshold"], meta["alpha"]
        return monitor


def episode_means(scores: np.ndarray, episode_ids: Sequence[str]) -> dict[str, float]:
    """Mean score per episode id (a run's decisions carry their episode's id)."""
    sums: dict[str, list[float]] = {}
    for score, eid in zip(np.asarray(scores).tolist(), episode_ids):
        sums.setdefault(eid, []).append(score)
    return {eid: float(np.mean(v)) for eid, v in sums.items()}


class ContextShiftModule(TensorDictModuleBase):
    """Appended after a policy: writes ``context_shift/score`` and ``context_shift/flag`` per query.

    Reads ``policy_query/context``; never touches the action.

    Examples:
        >>> from tensordict import TensorDict
        >>> g = np.random.default_rng(0)
        >>> monitor = ContextShiftMonitor(k=5).fit(g.normal(size=(50, 4)))
        >>> _ = monitor.calibrate(g.normal(size=(20, 4)), alpha=0.2)
        >>> td = ContextShiftModule(monitor)(TensorDict({"policy_query": {"context": torch.ones(3, 4)}}, [3]))
        >>> td["context_shift", "flag"].shape
        torch.Size([3])
    """

    in_keys = [keys.POLICY_CONTEXT_KEY]
    out_keys = [SCORE_KEY, FLAG_KEY]

    def __init__(self, monitor: ContextShiftMonitor):
        super().__init__()
        self.monitor = monitor

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        context = tensordict.get(keys.POLICY_CONTEXT_KEY)
        scores, flags = self.monitor.flag(context.reshape(-1, context.shape[-1]))
        shape = context.shape[:-1]
        tensordict.set(SCORE_KEY, torch.from_numpy(scores).float().reshape(shape))
        tensordict.set(FLAG_KEY, torch.from_numpy(flags).reshape(shape))
        return tensordict


def _matrix(x, what: str) -> np.ndarray:
    x = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    x = x.astype(np.float64)
    if x.ndim != 2 or len(x) == 0:
        raise CalibrationError(f"{what} must be a non-empty (N, e) matrix, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise CalibrationError(f"{what} contain NaN or infinite values")
    if (np.linalg.norm(x, axis=1) == 0).any():
        raise CalibrationError(f"{what} contain a zero vector, whose cosine distance is undefined")
    return x


__all__ = ["ContextShiftModule", "ContextShiftMonitor", "episode_means"]
