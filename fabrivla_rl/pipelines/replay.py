"""Replaying stored episodes by seed, with control-rate video, and checking they come out the same.

A run's episodes are a function of their plan items (task, layout seed, condition, rollout:
the noise seeds) and the policy, so running one item again in a fresh one-episode run
reproduces it. After a ranking has picked the episodes worth watching (the review page's
top and bottom), :func:`replay_with_video` runs each again with ``video`` on (every control
step rendered, :mod:`fabrivla_rl.collectors.video`), compares the replay's outcome with the
stored row (and the executed actions, step for step), and puts the MP4 where the review page links it (``RUN/videos/<item>.mp4``).
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

from fabrivla_rl.collectors import CollectConfig, RunBuffer
from fabrivla_rl.data.plan import RunPlan

#: Tolerances of the check: relative on the largest radius, absolute on the executed actions (env
#: units; a one-row policy batch may round differently from the run's batch of several workers).
RADIUS_RTOL, ACTION_ATOL = 1e-4, 1e-4
OUTCOME = ("success", "first_success_step", "length", "decisions", "constraint_events", "failed")


@dataclass(frozen=True)
class Replay:
    """One replayed episode: whether it came out as stored, and its video."""

    item: int
    matches: bool
    stored: dict
    replayed: dict
    video: Path | None


def _outcome(row) -> dict:
    return {k: getattr(row, k) for k in (*OUTCOME, "max_radius")}


def _same(a: dict, b: dict) -> bool:
    if any(a[k] != b[k] for k in OUTCOME):
        return False
    ra, rb = a["max_radius"], b["max_radius"]
    if ra is None or rb is None or not (math.isfinite(ra) and math.isfinite(rb)):
        return ra == rb or (ra is not None and rb is not None and math.isnan(ra) and math.isnan(rb))
    return abs(ra - rb) <= RADIUS_RTOL * max(abs(ra), 1e-9)


def replay_with_video(run_dir, items, loaded, config: CollectConfig, *, scratch, say=print) -> list[Replay]:
    """Replay ``items`` of the run in ``run_dir`` with ``loaded`` (the run's policy) and ``config``
    (its collection settings); the replays' buffers go to ``scratch``.

    Examples:
        >>> replays = replay_with_video("runs/stress/run", [3, 17], loaded, plan.collect_config(), scratch="runs/replays")
        >>> [r.matches for r in replays], replays[0].video
        ([True, True], PosixPath('runs/stress/run/videos/000003.mp4'))
    """
    from fabrivla_rl.pipelines.collection import run_plan

    run_dir, scratch = Path(run_dir), Path(scratch)
    run = RunBuffer(run_dir)
    plan, stored = run.plan(), {r.item: r for r in run.episode_rows()}
    out = []
    for item in items:
        one = RunPlan([replace(plan[item], item=0)])
        tmp = scratch / f"{item:06d}"
        shutil.rmtree(tmp, ignore_errors=True)  # a replay is redone whole, never resumed
        run_plan(one, tmp, loaded, replace(config, video=True, workers=1), progress=False, say=lambda *a, **k: None)
        again = RunBuffer(tmp)
        replayed, before = _outcome(again.episode_rows()[0]), _outcome(stored[item])
        a, b = run.episode_decisions(item)["executed"], again.episode_decisions(0)["executed"]
        same_actions = a.shape == b.shape and bool((a - b).abs().max() <= ACTION_ATOL) if len(a) else len(b) == 0
        matches = same_actions and _same(before, replayed)
        video = tmp / "videos" / "000000.mp4"
        if not video.exists():
            video = None
        elif matches:  # only a faithful replay becomes the episode's video
            target = run_dir / "videos" / f"{item:06d}.mp4"
            target.parent.mkdir(parents=True, exist_ok=True)
            video = video.replace(target)
        else:
            say(f"warning: the replay of episode {item} differs from the stored one ({before} -> {replayed})")
        out.append(Replay(item, matches, before, replayed, video))
    return out
