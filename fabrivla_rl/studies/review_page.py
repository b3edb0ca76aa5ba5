"""A static, risk-ranked review page of a run: one HTML file that opens from disk, no server.

Episodes are listed from the highest to the lowest risk score, each with its outcome, task
and condition, the frames the policy saw at its decisions (the thumbnails the buffers keep),
the per-decision max radius as a small trace, and a link to the episode's video when one was
recorded. The default risk score is comparable across tasks: the episode's largest
per-decision rank among a calibration's decisions *of the same task*
(:meth:`~fabrivla_rl.policies.jcac.conformal.Calibration.risk`), so a task with large actions
does not fill the top of the list; the raw largest radius (env units) is a column. The page
says which calibration produced the boxes and which one the ranks are taken against, with
each task's typical radius for context. Without a calibration that holds per-task references
the page ranks by the raw radius and says so.
Selects filter by task, condition and outcome. Everything is inlined (thumbnails as PNG
data URIs, traces as SVG), so the file can be mailed or archived on its own.

Examples:
    >>> boxes = Calibration.load("runs/demo/jcac/calibration_transformer.json")
    >>> write_review_page("runs/demo/closed_loop/run", "runs/demo/report/review.html", calibration=boxes)
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from pathlib import Path

import numpy as np

from fabrivla_rl.data import RunBuffer

MAX_FRAMES = 12  # thumbnails per episode (evenly spaced over its decisions)
VIDEO_NAMES = ("video.mp4", "video.webm", "video.gif")


def _png(chw: np.ndarray) -> str:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(chw.transpose(1, 2, 0))).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _trace(values: list[float], width: int = 220, height: int = 48) -> str:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return '<span class="none">no radius</span>'
    top = max(finite) or 1.0
    step = width / max(1, len(values) - 1)
    points = " ".join(
        f"{i * step:.1f},{height - 4 - (v / top) * (height - 8):.1f}" for i, v in enumerate(values) if math.isfinite(v)
    )
    return (
        f'<svg class="trace" width="{width}" height="{height}" viewBox="0 0 {width} {height}">'
        f'<polyline fill="none" stroke="#c0392b" stroke-width="1.5" points="{points}"/>'
        f'<text x="2" y="10" font-size="9">max {top:.3g}</text></svg>'
    )


def ranking_calibration(calibration, risk_calibration):
    """The calibration whose per-task references rank the episodes (None: rank by the raw radius)."""
    ranks = risk_calibration if risk_calibration is not None else calibration
    return ranks if ranks is not None and ranks.task_max_sigma else None


def episode_video(run_dir: str | Path, item: int) -> Path | None:
    """The episode's video: where ``collect --video`` writes it (``OUT/videos/<item>.mp4``), else in its episode folder."""
    candidates = [Path(run_dir) / "videos" / f"{item:06d}.mp4"]
    candidates += [Path(run_dir) / "episodes" / f"{item:06d}" / n for n in VIDEO_NAMES]
    return next((p for p in candidates if p.exists()), None)


def episode_cards(run_dir: str | Path, ranks=None) -> list[dict]:
    """Per episode: what the page shows, by descending risk (None last).

    ``ranks``: a :class:`~fabrivla_rl.policies.jcac.conformal.Calibration` with per-task
    references (the risk is then the comparable score); None: the raw largest radius.
    """
    run = RunBuffer(run_dir)
    cards = []
    for row in run.episode_rows():
        d = run.episode_decisions(row.item)
        radii = d["max_radius"].float().tolist() if "max_radius" in d.keys() else []
        comparable = None
        if ranks is not None and "sigma" in d.keys() and len(d):
            risks = [ranks.risk(row.task, s) for s in d["sigma"].flatten(1).amax(1).double().tolist()]
            comparable = max(risks) if risks and all(math.isfinite(r) for r in risks) else None
        frames = []
        if "thumbnail" in d.keys():
            thumbs = d["thumbnail"]
            camera = next(iter(thumbs.keys()))
            images = thumbs[camera].numpy()
            picks = np.unique(np.linspace(0, len(images) - 1, min(MAX_FRAMES, len(images))).round().astype(int))
            frames = [_png(images[i]) for i in picks] if len(images) else []
        video = episode_video(run_dir, row.item)
        raw = row.max_radius if row.max_radius is not None and math.isfinite(row.max_radius) else None
        score = comparable if ranks is not None else raw
        cards.append(
            {
                "item": row.item,
                "task": row.task,
                "condition": row.condition,
                "success": bool(row.success),
                "seed": row.seed,
                "decisions": row.decisions,
                "score": score,
                "raw": raw,
                "radii": radii,
                "frames": frames,
                "video": video,
            }
        )
    cards.sort(key=lambda c: (c["score"] is None, -(c["score"] or 0.0), -(c["raw"] or 0.0), c["item"]))
    return cards


def _calibration_context(calibration, ranks, tasks: list[str]) -> str:
    """Which calibration produced the boxes, which one ranks them, and each task's typical radius."""
    boxes = "not recorded" if calibration is None else html.escape(calibration.label())
    q = "" if calibration is None else f" (q̂ = {calibration.q_hat:.3g}, n = {calibration.n})"
    if ranks is None:
        ranking = (
            "the episode's largest JCAC radius in env action units (no calibration with per-task references was "
            "given, so tasks with large actions rank first)"
        )
        return f'<p id="calibration">Boxes: {boxes}{q}. Risk score: {ranking}.</p>'
    ranking = (
        "the episode's largest per-decision rank among the calibration decisions of its own task "
        f"({html.escape(ranks.label())}; 0: below all of them, near 1: above all): comparable across tasks and "
        'computed without a reference action. The raw largest radius (env units) is a column and a "sort by" choice.'
    )
    rows = []
    for task in tasks:
        sigmas = (ranks.task_max_sigma or {}).get(task)
        if not sigmas:
            rows.append(f"<tr><td>{html.escape(task)}</td><td>0</td><td>—</td><td>—</td></tr>")
            continue
        scale = calibration.q_hat if calibration is not None else ranks.q_hat
        median, p90 = (float(np.quantile(sigmas, q)) * scale for q in (0.5, 0.9))
        rows.append(
            f"<tr><td>{html.escape(task)}</td><td>{len(sigmas)}</td><td>{median:.3g}</td><td>{p90:.3g}</td></tr>"
        )
    table = (
        '<table id="task-context"><thead><tr><th>task</th><th>calibration decisions</th>'
        "<th>typical largest radius (median)</th><th>P90</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table>"
    )
    return f'<p id="calibration">Boxes: {boxes}{q}. Risk score: {ranking}</p>{table}'


def _options(name: str, values) -> str:
    opts = "".join(f'<option value="{html.escape(v)}">{html.escape(v)}</option>' for v in sorted(set(values)))
    return f'<label>{name} <select id="f-{name}" onchange="applyFilters()"><option value="">all</option>{opts}</select></label>'


def write_review_page(
    run_dir: str | Path,
    out: str | Path,
    title: str = "Risk-ranked episodes",
    *,
    calibration=None,
    risk_calibration=None,
) -> Path:
    """Write the page for the run in ``run_dir`` to ``out``; returns its path.

    ``calibration``: the JCAC artifact the run's boxes came from (its label is shown);
    ``risk_calibration``: the one whose per-task calibration decisions rank the episodes
    (default: ``calibration``; it must share its scale head, e.g. an on-policy artifact of it).
    """
    out = Path(out)
    ranks = ranking_calibration(calibration, risk_calibration)
    cards = episode_cards(run_dir, ranks)
    rows = []
    for rank, c in enumerate(cards, 1):
        outcome = "success" if c["success"] else "failure"
        frames = (
            "".join(f'<img src="{f}" alt="decision frame">' for f in c["frames"])
            or '<span class="none">no frames</span>'
        )
        # relative to the page, so the report folder and its run can move together
        link = Path(os.path.relpath(Path(c["video"]).resolve(), out.resolve().parent)).as_posix() if c["video"] else ""
        video = f'<a class="video" href="{html.escape(link)}">video</a>' if c["video"] else ""
        score = "—" if c["score"] is None else f"{c['score']:.3f}"
        raw = "—" if c["raw"] is None else f"{c['raw']:.4g}"
        rows.append(
            f'<tr class="episode" data-task="{html.escape(c["task"])}" data-condition="{html.escape(c["condition"])}" '
            f'data-outcome="{outcome}" data-score="{"" if c["score"] is None else repr(c["score"])}" '
            f'data-raw="{"" if c["raw"] is None else repr(c["raw"])}" data-order="{rank}">'
            f'<td>{rank}</td><td class="score">{score}</td><td class="raw">{raw}</td><td class="{outcome}">{outcome}</td>'
            f"<td>{html.escape(c['task'])}<br><small>seed {c['seed']}, item {c['item']}</small></td>"
            f'<td><code>{html.escape(c["condition"])}</code></td><td class="frames">{frames}</td>'
            f"<td>{_trace(c['radii'])}</td><td>{video}</td></tr>"
        )
    filters = " ".join(
        [
            _options("task", [c["task"] for c in cards]),
            _options("condition", [c["condition"] for c in cards]),
            _options("outcome", ["success", "failure"]),
            '<label>sort by <select id="sort" onchange="sortRows()"><option value="score">risk score</option>'
            '<option value="raw">largest radius (env units)</option></select></label>',
        ]
    )
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; }} table {{ border-collapse: collapse; }}
td, th {{ border-bottom: 1px solid #ddd; padding: 4px 8px; vertical-align: middle; text-align: left; }}
.frames img {{ width: 48px; height: 48px; margin-right: 2px; image-rendering: pixelated; }}
.success {{ color: #1e8449; font-weight: bold; }} .failure {{ color: #c0392b; font-weight: bold; }}
.none {{ color: #999; }} #count {{ margin-left: 1em; color: #555; }}
</style></head><body>
<h1>{html.escape(title)}</h1>
<p>{len(cards)} episodes from <code>{html.escape(str(run_dir))}</code>, ranked by risk score (episodes without
one last). Frames: what the policy saw at its decisions.</p>
{_calibration_context(calibration, ranks, sorted({c["task"] for c in cards}))}
<p>{filters}<span id="count"></span></p>
<table id="episodes"><thead><tr><th>rank</th><th>risk score</th><th>largest radius</th><th>outcome</th><th>task</th><th>condition</th>
<th>decision frames</th><th>max radius per decision</th><th></th></tr></thead>
<tbody>
{chr(10).join(rows)}
</tbody></table>
<script>
function applyFilters() {{
  const want = {{}};
  for (const name of ["task", "condition", "outcome"]) want[name] = document.getElementById("f-" + name).value;
  let shown = 0;
  for (const row of document.querySelectorAll("tr.episode")) {{
    const ok = Object.entries(want).every(([k, v]) => !v || row.dataset[k] === v);
    row.style.display = ok ? "" : "none";
    if (ok) shown += 1;
  }}
  document.getElementById("count").textContent = shown + " shown";
}}
function sortRows() {{
  // descending by the chosen key, episodes without one last; ties keep the page's order
  const key = document.getElementById("sort").value;
  const body = document.querySelector("#episodes tbody");
  const rows = Array.from(body.querySelectorAll("tr.episode"));
  const value = (row) => (row.dataset[key] === "" ? -Infinity : parseFloat(row.dataset[key]));
  rows.sort((a, b) => value(b) - value(a) || parseInt(a.dataset.order) - parseInt(b.dataset.order));
  rows.forEach((row, i) => {{ row.cells[0].textContent = i + 1; body.appendChild(row); }});
}}
applyFilters();
</script>
</body></html>
"""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page)
    return out
