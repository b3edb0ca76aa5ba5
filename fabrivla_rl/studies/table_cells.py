"""Markdown cells the study reports share: an AUROC with its bootstrap CI, and a paired difference.

The dictionaries are those of :mod:`fabrivla_rl.analysis.failure_ranking`; one formatter keeps
"not defined" worded alike across reports (with the reason the analysis gave).

Examples:
    >>> auroc_cell({"defined": True, "auroc": 0.71, "ci95": [0.6, 0.8]})
    '0.710 (0.600–0.800)'
    >>> auroc_cell({"defined": False, "reason": "one class only"})
    'not defined (one class only)'
    >>> difference_cell({"defined": True, "difference": 0.05, "ci95": [-0.01, 0.11]})
    '+0.050 (-0.010 to +0.110)'
"""

from __future__ import annotations


def auroc_cell(r: dict | None) -> str:
    """``AUROC (lo–hi)``, or ``not defined (reason)`` when one class is absent."""
    if not r or not r.get("defined"):
        return "not defined" + (f" ({r['reason']})" if r and r.get("reason") else "")
    ci = r.get("ci95")
    return f"{r['auroc']:.3f}" + (f" ({ci[0]:.3f}–{ci[1]:.3f})" if ci else "")


def difference_cell(d: dict | None) -> str:
    """``+Δ (lo to hi)`` of a paired difference, or ``—`` when it is not defined."""
    if not d or not d.get("defined") or d.get("difference") is None:
        return "—"
    ci = d.get("ci95")
    return f"{d['difference']:+.3f}" + (f" ({ci[0]:+.3f} to {ci[1]:+.3f})" if ci else "")
