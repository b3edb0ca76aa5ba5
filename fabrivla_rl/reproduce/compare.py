"""Whether two output trees of one command hold the same results: everything but time and process identity.

What records time or how it ran (``latency_s`` columns, a run's ``threads.json``, ``seconds`` / ``*_s`` / ``*_per_s`` JSON fields and a
report's ``timing`` section, the ``samples_per_s`` log, Markdown lines and table columns that
state how long something took), what names a run's process (``.writer.lock``), the digests
that cover the timing columns and the claim ledger are not compared. JSON compares after
dropping those fields (NaN equals NaN), Markdown / HTML after dropping those lines and cells,
both with the run directory's path replaced; a CSV training log compares as the value its reader
returns per step (a resumed run repeats the steps since its last checkpoint). With a tolerance,
float tensors and numbers compare within it and figures are not compared (their data are).

The chaos harness (``benchmarks/chaos.py``) compares a resumed run with an uninterrupted one
this way; ``fabrivla-rl reproduce`` a regenerated result with the committed one.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

#: Files that record when or by whom, not what: never compared.
UNCOMPARED = re.compile(
    r"(^|/)(\.writer\.lock|\.digest|\.claims(/.*)?|samples_per_s\.csv|latency_s\.memmap|timing\.json|stage_times\.json|threads\.json)$"
)
#: JSON fields that record time, or how much of a run this invocation did.
TIMING_KEY = re.compile(
    r"^(seconds|timing|latency_ms|.*_ms|started|elapsed|wall|.*_s|.*_per_s|.*_s_per_.*|.*_seconds|ran|already_done|first_batch_at)$"
)
#: Markdown table columns that hold a time (their cells are not compared).
TIMING_COLUMN = re.compile(r"(?i)(\bs ?/ ?(ep|episode|decision)|\bseconds\b|\btime\b|/s\b|_s\b)")
#: Lines of a Markdown / HTML report that state how long this invocation took.
TIMING_LINE = re.compile(
    r"(?i)(time on this machine|wall time|time of this run|\bin \d+(\.\d+)? ?(s|min)\b|\b\d+(\.\d+)? min\b|\d s/ep|_per_s|\d ms\b)"
)


def drop_timing(value):
    if isinstance(value, dict):
        return {k: drop_timing(v) for k, v in value.items() if not TIMING_KEY.match(str(k))}
    if isinstance(value, list):
        return [drop_timing(v) for v in value]
    return value


def _csv_log(path: Path) -> dict:
    """``step -> value`` as the log reader sees it (the last line of a repeated step)."""
    with path.open() as f:
        return {row[0]: row[1] for row in csv.reader(f) if row}


def _text(path: Path, root: Path) -> str:
    """A file's text with its run directory's path replaced (artifacts may name paths inside it)."""
    return path.read_text().replace(str(root), "<OUT>")


def _untimed(text: str) -> list[str]:
    """The lines that do not state a time; in Markdown tables, the cells of timing columns blanked."""
    kept, timing = [], set()
    for line in text.splitlines():
        if TIMING_LINE.search(line):
            continue
        if line.startswith("|"):
            cells = line.strip().strip("|").split("|")
            if not any(c.strip() and set(c.strip()) <= set("-:") for c in cells) and not timing:
                timing = {i for i, c in enumerate(cells) if TIMING_COLUMN.search(c)}  # a header row
            line = "|".join("" if i in timing else c for i, c in enumerate(cells))
        else:
            timing = set()  # the table ended
        kept.append(line)
    return kept


def comparable_bytes(path: Path, root: Path, bases: tuple[str, ...] = ()) -> bytes:
    """What of a file is compared, as bytes: JSON without its timing fields (canonical), a report
    without its timing lines and cells, a training log as its reader sees it, else the file's bytes.
    Each of ``bases`` (checkout paths: this one, the one a result was made in) reads ``<BASE>`` in the
    text of JSON and reports, so a result that names its own paths digests the same in any checkout."""
    rel = path.relative_to(root).as_posix()

    def text() -> str:
        out = path.read_text()
        for base in sorted(bases, key=len, reverse=True):
            out = out.replace(base, "<BASE>")
        return out

    if rel.endswith(".json"):
        return json.dumps(drop_timing(json.loads(text())), sort_keys=True).encode()
    if rel.endswith(".csv") and "/logs/" in f"/{rel}":
        return json.dumps(_csv_log(path), sort_keys=True).encode()
    if rel.endswith((".md", ".html", ".txt")):
        return "\n".join(_untimed(text())).encode()
    return path.read_bytes()


def compared_files(root: Path) -> dict[str, Path]:
    """The files under ``root`` that are compared, by relative path."""
    return _files(root)


def _files(root: Path) -> dict[str, Path]:
    out = {}
    for path in root.rglob("*"):
        rel = path.relative_to(root).as_posix()
        if path.is_file() and not UNCOMPARED.search(rel):
            out[rel] = path
    return out


NUMBER = re.compile(r"-?\d+(?:\.(\d+))?(?:e-?\d+)?")


def close_values(a, b, atol: float | None) -> bool:
    """JSON values equal (NaN equals NaN: a report writes NaN where a cell is undefined); with ``atol``,
    numbers within it (or a relative 1e-5)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(close_values(a[k], b[k], atol) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(close_values(x, y, atol) for x, y in zip(a, b))
    if isinstance(a, float | int) and isinstance(b, float | int) and not isinstance(a, bool):
        if a == b or (a != a and b != b):
            return True
        return atol is not None and abs(a - b) <= max(atol, 1e-5 * abs(a))
    return a == b


def _close_text(a: list[str], b: list[str], atol: float) -> bool:
    """Report lines equal but for printed numbers within ``atol`` or one unit of their last digit."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if NUMBER.sub("#", x) != NUMBER.sub("#", y):
            return False
        for mx, my in zip(NUMBER.finditer(x), NUMBER.finditer(y)):
            unit = 10.0 ** -len(mx.group(1) or "")
            if abs(float(mx.group()) - float(my.group())) > max(atol, 1.01 * unit):
                return False
    return True


def _close_tensor(x: Path, y: Path, atol: float) -> bool:
    import numpy as np

    meta = json.loads((x.parent / "meta.json").read_text()).get(x.stem, {})
    dtype = {"torch.float32": np.float32, "torch.float64": np.float64}.get(meta.get("dtype"))
    if dtype is None:  # integers, booleans, images: exactly
        return False
    a, b = np.fromfile(x, dtype=dtype), np.fromfile(y, dtype=dtype)
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-5, atol=atol, equal_nan=True))


def _close_table(x: Path, y: Path, atol: float) -> bool:
    """Two compact tables equal but for floats within ``atol`` (a relative 1e-5)."""
    import pandas as pd

    a, b = pd.read_parquet(x), pd.read_parquet(y)
    try:
        pd.testing.assert_frame_equal(a, b, check_exact=False, atol=atol, rtol=1e-5)
    except AssertionError:
        return False
    return True


def differences(
    reference: Path,
    resumed: Path,
    atol: float | None = None,
    names=("the uninterrupted run", "the resumed run"),
    leave_out: tuple[str, ...] = (),
) -> list[str]:
    """What differs between two output trees, beyond time and process identity (empty: equal); with
    ``atol``, float tensors and numbers within it, and figures are not compared (their data are).
    ``names`` say which tree a file is only in; ``leave_out`` names relative paths neither tree is asked for."""
    a, b = ({k: v for k, v in _files(t).items() if k not in leave_out} for t in (reference, resumed))
    diffs = [f"only in {names[0]}: {p}" for p in sorted(a.keys() - b.keys())]
    diffs += [f"only in {names[1]}: {p}" for p in sorted(b.keys() - a.keys())]
    for rel in sorted(a.keys() & b.keys()):
        x, y = a[rel], b[rel]
        if rel.endswith(".json"):
            u, v = (drop_timing(json.loads(_text(p, r))) for p, r in ((x, reference), (y, resumed)))
            same = close_values(u, v, atol)
        elif rel.endswith(".csv") and "/logs/" in f"/{rel}":
            same = _csv_log(x) == _csv_log(y)
        elif rel.endswith((".md", ".html", ".txt")):
            u, v = _untimed(_text(x, reference)), _untimed(_text(y, resumed))
            same = u == v or (atol is not None and _close_text(u, v, atol))
        elif atol is not None and rel.endswith((".png", ".mp4")):
            same = True
        else:
            same = x.read_bytes() == y.read_bytes()
            if not same and atol is not None and rel.endswith(".memmap"):
                same = _close_tensor(x, y, atol)
            if not same and atol is not None and rel.endswith(".parquet"):
                same = _close_table(x, y, atol)
        if not same:
            diffs.append(f"differs: {rel}")
    return diffs


def first_of(name: str, found: list[str]) -> list[str]:
    """``found`` as one line for entry ``name``: the first problem and how many more (empty: none)."""
    return [f"{name}: {found[0]}" + (f" (and {len(found) - 1} more)" if len(found) > 1 else "")] if found else []


def partial_reads(out: Path) -> list[str]:
    """Committed directories (a ``.digest`` beside them) whose contents do not verify: what a reader could misread."""
    from fabrivla_rl.data.atomic import DIGEST_FILE, verify_directory

    bad = []
    for digest in out.rglob(DIGEST_FILE):
        if any(part.startswith((".tmp-", ".quarantine")) for part in digest.parent.relative_to(out).parts):
            continue
        problem = verify_directory(digest.parent)
        if problem:
            bad.append(f"{digest.parent.relative_to(out)}: {problem}")
    for path in out.rglob("*.json"):
        if not any(p.startswith(".") for p in path.relative_to(out).parts):
            try:
                json.loads(path.read_text())
            except ValueError:
                bad.append(f"{path.relative_to(out)}: not valid JSON")
    return bad
