"""A static, risk-ranked review page of a run: one HTML file that opens from disk, no server.

Episodes are listed from the highest to the lowest risk score (the episode's largest JCAC
radius; episodes without one last), each with its outcome, task and condition, the frames
the policy saw at its decisions (the thumbnails the buffers keep), the per-decision max
radius as a small trace, and a link to the episode's video when one was recorded.
Selects filter by task, condition and outcome. Everything is inlined (thumbnails as PNG
data URIs, traces as SVG), so the file can be mailed or archived on its own.

Examples:
    >>> write_review_page("runs/demo/closed_loop/run", "runs/demo/report/review.html")
"""

from __future__ import annotations

import base64
import html
import io
import math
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


def episode_cards(run_dir: str | Path) -> list[dict]:
    """Per episode: what the page shows, ranked by descending risk score (None last)."""
    run = RunBuffer(run_dir)
    cards = []
    for row in run.episode_rows():
        d = run.episode_decisions(row.item)
        radii = d["max_radius"].float().tolist() if "max_radius" in d.keys() else []
        frames = []
        if "thumbnail" in d.keys():
            thumbs = d["thumbnail"]
            camera = next(iter(thumbs.keys()))
            images = thumbs[camera].numpy()
            picks = np.unique(np.linspace(0, len(images) - 1, min(MAX_FRAMES, len(images))).round().astype(int))
            frames = [_png(images[i]) for i in picks] if len(images) else []
        episode_dir = Path(run_dir) / "episodes" / f"{row.item:06d}"
        video = next((episode_dir / n for n in VIDEO_NAMES if (episode_dir / n).exists()), None)
        score = row.max_radius if row.max_radius is not None and math.isfinite(row.max_radius) else None
        cards.append(
            {
                "item": row.item,
                "task": row.task,
                "condition": row.condition,
                "success": bool(row.success),
                "seed": row.seed,
                "decisions": row.decisions,
                "score": score,
                "radii": radii,
                "frames": frames,
                "video": video,
            }
        )
    cards.sort(key=lambda c: (c["score"] is None, -(c["score"] or 0.0), c["item"]))
    return cards


def _options(name: str, values) -> str:
    opts = "".join(f'<option value="{html.escape(v)}">{html.escape(v)}</option>' for v in sorted(set(values)))
    return f'<label>{name} <select id="f-{name}" onchange="applyFilters()"><option value="">all</option>{opts}</select></label>'


def write_review_page(run_dir: str | Path, out: str | Path, title: str = "Risk-ranked episodes") -> Path:
    """Write the page for the run in ``run_dir`` to ``out``; returns its path."""
    out = Path(out)
    cards = episode_cards(run_dir)
    rows = []
    for rank, c in enumerate(cards, 1):
        outcome = "success" if c["success"] else "failure"
        frames = (
            "".join(f'<img src="{f}" alt="decision frame">' for f in c["frames"])
            or '<span class="none">no frames</span>'
        )
        video = f'<a href="{html.escape(Path(c["video"]).resolve().as_uri())}">video</a>' if c["video"] else ""
        score = "—" if c["score"] is None else f"{c['score']:.4g}"
        rows.append(
            f'<tr class="episode" data-task="{html.escape(c["task"])}" data-condition="{html.escape(c["condition"])}" '
            f'data-outcome="{outcome}" data-score="{"" if c["score"] is None else repr(c["score"])}">'
            f'<td>{rank}</td><td class="score">{score}</td><td class="{outcome}">{outcome}</td>'
            f"<td>{html.escape(c['task'])}<br><small>seed {c['seed']}, item {c['item']}</small></td>"
            f'<td><code>{html.escape(c["condition"])}</code></td><td class="frames">{frames}</td>'
            f"<td>{_trace(c['radii'])}</td><td>{video}</td></tr>"
        )
    filters = " ".join(
        [
            _options("task", [c["task"] for c in cards]),
            _options("condition", [c["condition"] for c in cards]),
            _options("outcome", ["success", "failure"]),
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
<p>{len(cards)} episodes from <code>{html.escape(str(run_dir))}</code>, ranked by risk score: the episode's largest
JCAC radius (env action units; episodes without one last). Frames: what the policy saw at its decisions.</p>
<p>{filters}<span id="count"></span></p>
<table id="episodes"><thead><tr><th>rank</th><th>risk score</th><th>outcome</th><th>task</th><th>condition</th>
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
applyFilters();
</script>
</body></html>
"""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page)
    return out
