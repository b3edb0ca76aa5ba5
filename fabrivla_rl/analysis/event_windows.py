"""Event-aligned windows: the radius just before a constraint event against matched control windows.

A constraint event (a collision with a hazard object, a toppled hazard) happens at one
control step of one rollout. Its *pre-event window* of W control steps is [t − W, t); the
window's score is the largest JCAC radius over the decisions whose executed prefixes
overlap it. Its *controls* are the same steps [t − W, t) in the other rollouts of the same
configuration (task and initial state) that were still running at t and had no event up to
t + W (so a control window is not itself the run-up to an event): matched in time and
configuration, so the comparison is not between easy and hard configurations or early and
late moments. An event is valid when its window lies inside the
episode (t ≥ W) and it has at least one control. The AUROC of event windows (positive)
against control windows comes from :func:`fabrivla_rl.analysis.failure_ranking.failure_auroc`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Rollout:
    """What the event study needs of one rollout.

    ``decision_steps``/``executed_steps``: per decision, the control step it started at and how
    many steps it ran; ``max_radius``: its largest JCAC radius; ``events``: control steps of
    the constraint events; ``length``: control steps run.
    """

    episode: int
    configuration: str
    length: int
    decision_steps: np.ndarray
    executed_steps: np.ndarray
    max_radius: np.ndarray
    events: tuple[int, ...] = ()


def window_score(rollout: Rollout, start: int, stop: int) -> float:
    """Max radius over the decisions whose prefixes [s, s + n) overlap the window [start, stop)."""
    s, n = np.asarray(rollout.decision_steps), np.asarray(rollout.executed_steps)
    overlap = (s < stop) & (s + n > start)
    return float(np.max(np.asarray(rollout.max_radius)[overlap])) if overlap.any() else float("nan")


def event_windows(rollouts: list[Rollout], window: int) -> dict:
    """Event and matched control windows of width ``window`` (control steps), with their scores.

    Returns ``events`` (one dict per event: episode, configuration, step, valid, why, score,
    controls = list of (episode, score)) and the flat ``scores``/``is_event`` arrays of the
    valid events and their controls, ready for an AUROC.

    Examples:
        >>> a = Rollout(0, "c", 40, np.array([0, 5, 10, 15]), np.full(4, 5), np.array([.1, .2, .9, .3]), events=(14,))
        >>> b = Rollout(1, "c", 40, np.array([0, 5, 10, 15]), np.full(4, 5), np.array([.1, .2, .4, .3]))
        >>> out = event_windows([a, b], window=10)
        >>> out["scores"], out["is_event"]
        ([0.9, 0.4], [True, False])
    """
    if window < 1:
        raise ValueError(f"an event window spans >= 1 control step, got {window}")
    by_config: dict[str, list[Rollout]] = {}
    for r in rollouts:
        by_config.setdefault(r.configuration, []).append(r)
    events, scores, is_event = [], [], []
    for r in rollouts:
        for t in r.events:
            start = t - window
            row = {
                "episode": r.episode,
                "configuration": r.configuration,
                "step": int(t),
                "valid": False,
                "why": "",
                "score": None,
                "controls": [],
            }
            if start < 0:
                row["why"] = f"the event at step {t} leaves no full {window}-step window before it"
                events.append(row)
                continue
            controls = [
                c
                for c in by_config[r.configuration]
                if c.episode != r.episode and c.length >= t and not any(e <= t + window for e in c.events)
            ]
            row["score"] = window_score(r, start, t)
            row["controls"] = [(c.episode, window_score(c, start, t)) for c in controls]
            row["controls"] = [(e, s) for e, s in row["controls"] if np.isfinite(s)]
            if not row["controls"]:
                row["why"] = "no rollout of the same configuration was running and event-free around that step"
            elif not np.isfinite(row["score"]):
                row["why"] = "no decision overlaps the window"
            else:
                row["valid"] = True
                scores += [row["score"], *(s for _, s in row["controls"])]
                is_event += [True] + [False] * len(row["controls"])
            events.append(row)
    return {
        "window": window,
        "events": events,
        "valid_events": sum(e["valid"] for e in events),
        "scores": scores,
        "is_event": is_event,
    }


__all__ = ["Rollout", "event_windows", "window_score"]
