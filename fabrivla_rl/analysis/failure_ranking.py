"""How well an episode-level score ranks eventual failures (non-success = positive).

Pure functions over arrays (one entry per episode), shared by the stress study and the
later suites' studies:

* :func:`failure_auroc`: scikit-learn's ROC AUC with a seeded episode bootstrap (optionally
  resampling within strata, e.g. per task), counting resamples that hold one class only;
  a condition whose episodes are all successes (or all failures) gets an explicit
  "not defined" result rather than an error;
* :func:`within_task_concordance`: the share of (failure, success) pairs *of the same task*
  that the score orders correctly. Pooled over tasks, an AUROC partly measures which task
  an episode belongs to (hard tasks fail more and may have larger radii); this does not.
"""

from __future__ import annotations

import numpy as np

# scikit-learn is imported where used (it costs ~0.5 s at import)


def _one_class(failed: np.ndarray) -> bool:
    return failed.all() or not failed.any()


def _rank_auc(failed: np.ndarray, scores: np.ndarray) -> float:
    """ROC AUC from midranks (the Mann–Whitney form; equals ``roc_auc_score``), ~20x faster per resample."""
    from scipy.stats import rankdata

    ranks = rankdata(scores)
    n_pos = int(failed.sum())
    return float((ranks[failed].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * (len(scores) - n_pos)))


def failure_auroc(scores, failed, *, strata=None, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> dict:
    """AUROC of ``scores`` for ``failed`` episodes with a percentile bootstrap CI.

    ``strata``: optional labels; the bootstrap then resamples episodes within each stratum
    (keeping its size), as for a design stratified by task or layout.

    Examples:
        >>> r = failure_auroc([0.1, 0.4, 0.35, 0.8], [False, False, True, True], n_boot=200)
        >>> r["auroc"], r["defined"]
        (0.75, True)
        >>> failure_auroc([0.1, 0.2], [False, False])["defined"]
        False
    """
    from sklearn.metrics import roc_auc_score

    scores, failed = np.asarray(scores, dtype=np.float64), np.asarray(failed, dtype=bool)
    if scores.shape != failed.shape or scores.ndim != 1:
        raise ValueError(f"scores and failed must be 1-d and of one length, got {scores.shape} and {failed.shape}")
    if not np.isfinite(scores).all():
        raise ValueError("scores contain NaN or infinite values")
    counts = {"n": int(len(scores)), "n_failures": int(failed.sum()), "n_successes": int((~failed).sum())}
    if len(scores) == 0 or _one_class(failed):
        return {
            "defined": False,
            "auroc": None,
            "ci95": None,
            **counts,
            "reason": "one class only: AUROC is not defined",
        }
    auroc = float(roc_auc_score(failed, scores))
    rng = np.random.default_rng(seed)
    groups = (
        [np.arange(len(scores))]
        if strata is None
        else [np.flatnonzero(np.asarray(strata) == s) for s in dict.fromkeys(np.asarray(strata).tolist())]
    )
    values, one_class = [], 0
    for _ in range(n_boot):
        index = np.concatenate([rng.choice(g, size=len(g), replace=True) for g in groups])
        if _one_class(failed[index]):
            one_class += 1
            continue
        values.append(_rank_auc(failed[index], scores[index]))
    tail = (1 - level) / 2 * 100
    ci = [float(np.percentile(values, tail)), float(np.percentile(values, 100 - tail))] if values else None
    return {
        "defined": True,
        "auroc": auroc,
        "ci95": ci,
        **counts,
        "n_boot": n_boot,
        "one_class_resamples": one_class,
        "stratified": strata is not None,
        "seed": seed,
    }


def paired_auroc_difference(a, b, failed, *, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> dict:
    """AUROC(b) − AUROC(a) of two scores of the same episodes, with a paired percentile bootstrap CI.

    Each resample draws episodes once and scores both on them, so the CI is that of the
    difference, not of two independent AUROCs.

    Examples:
        >>> d = paired_auroc_difference([0.1, 0.4, 0.35, 0.8], [0.1, 0.2, 0.5, 0.8], [False, False, True, True], n_boot=200)
        >>> d["difference"]
        0.25
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    failed = np.asarray(failed, dtype=bool)
    if not (a.shape == b.shape == failed.shape) or a.ndim != 1:
        raise ValueError(
            f"two scores and the outcomes must be 1-d and of one length, got {a.shape}, {b.shape}, {failed.shape}"
        )
    if len(a) == 0 or _one_class(failed):
        return {"defined": False, "difference": None, "ci95": None, "reason": "one class only: AUROC is not defined"}
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(n_boot):
        index = rng.integers(0, len(a), len(a))
        if _one_class(failed[index]):
            continue
        values.append(_rank_auc(failed[index], b[index]) - _rank_auc(failed[index], a[index]))
    tail = (1 - level) / 2 * 100
    ci = [float(np.percentile(values, tail)), float(np.percentile(values, 100 - tail))] if values else None
    return {
        "defined": True,
        "difference": _rank_auc(failed, b) - _rank_auc(failed, a),
        "ci95": ci,
        "n": int(len(a)),
        "n_boot": n_boot,
        "seed": seed,
    }


def within_task_concordance(scores, failed, tasks) -> dict:
    """P(score of a failure > score of a success of the same task), ties counting half.

    Returns the pooled concordance over all same-task pairs, the number of pairs, and the
    per-task values (``None`` for tasks with one class only). With one task this equals
    the AUROC (the Mann–Whitney identity).
    """
    scores, failed, tasks = np.asarray(scores, dtype=np.float64), np.asarray(failed, dtype=bool), np.asarray(tasks)
    wins, pairs, per_task = 0.0, 0, {}
    for task in dict.fromkeys(tasks.tolist()):
        m = tasks == task
        f, s = scores[m & failed], scores[m & ~failed]
        if len(f) == 0 or len(s) == 0:
            per_task[str(task)] = None
            continue
        diff = f[:, None] - s[None, :]
        w = float((diff > 0).sum() + 0.5 * (diff == 0).sum())
        per_task[str(task)] = {"concordance": w / diff.size, "pairs": int(diff.size)}
        wins, pairs = wins + w, pairs + diff.size
    return {"concordance": wins / pairs if pairs else None, "pairs": int(pairs), "per_task": per_task}
