"""Compact result tables: a study's episode and decision tables as Parquet, committed beside its report.

A run buffer holds images, prefixes and per-step arrays (hundreds of MB for an MT10 study);
what a report is computed from is far smaller: per episode its outcome, length and ranking
scores, per decision its radii, score and small flags. :func:`write_tables` keeps every scalar
column and arrays of at most :data:`ARRAY_LIMIT` values (stored flat, float32 for floats, their
shape in the file's metadata), leaves out thumbnails, policy contexts and per-step arrays, and leaves out what
records time (``latency_s``), so the same run writes the same bytes. Anyone recomputes a figure
with pandas alone::

    import pandas as pd
    episodes = pd.read_parquet("artifacts/stress_mt10_v3_mw312/tables/run.episodes.parquet")
    episodes.groupby("condition")["success"].mean()

A decision's ``observed_state`` is null where it equals its ``true_state`` (no observation
perturbation acted); :func:`read_table` fills it back.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fabrivla_rl.data.decision_table import TIMING_COLUMNS  # they record time, not results

#: Arrays with more values than this stay in the run buffer (per-step prefixes, contexts).
ARRAY_LIMIT = 8
TABLES = "tables"
#: A column stored as null where it equals another (the observed state is the simulator's own unless
#: an observation perturbation acts: two thirds of a table's bytes twice), filled back by :func:`read_table`.
SAME_AS = {"observed_state": "true_state"}


def run_buffers(root: str | Path) -> list[Path]:
    """Every run buffer under ``root`` (a folder with ``run.json`` and ``episodes/``), in path order."""
    root = Path(root)
    found = [p.parent for p in root.rglob("run.json") if (p.parent / "episodes").is_dir()]
    return sorted(p for p in found if not any(part.startswith(".") for part in p.relative_to(root).parts))


def table_name(root: Path, run: Path) -> str:
    """``runs/fixed-h5`` -> ``runs__fixed-h5``: one flat folder of tables per study."""
    rel = run.relative_to(root).as_posix()
    return "run" if rel == "." else rel.replace("/", "__")


def write_tables(root: str | Path, dest: str | Path | None = None, prefix: str = "") -> list[Path]:
    """Write ``<prefix><name>.episodes.parquet`` and ``<prefix><name>.decisions.parquet`` for every run
    buffer under ``root`` into ``dest`` (default ``root/tables``); returns the files written. A study
    whose runs live outside its folder names them with ``prefix`` as if they were inside it.

    Examples:
        >>> write_tables("artifacts/stress_mt10_v3_mw312")  # doctest: +SKIP
        [PosixPath('artifacts/stress_mt10_v3_mw312/tables/run.episodes.parquet'), ...]
    """
    from fabrivla_rl.data import RunBuffer

    root = Path(root)
    dest = Path(dest) if dest is not None else root / TABLES
    written = []
    for run in run_buffers(root):
        buffer = RunBuffer(run)
        name = prefix + table_name(root, run)
        episodes = _with_rollouts(buffer.episodes_frame(), buffer)
        episodes.attrs["run"] = buffer.record()  # what re-collecting an episode needs (reproduce --check)
        for kind, frame in (("episodes", episodes), ("decisions", buffer.decisions_frame())):
            written.append(write_table(frame, dest / f"{name}.{kind}.parquet"))
    return written


def write_table(frame, path: str | Path) -> Path:
    """One compact table (a frame of scalars and small arrays) as Parquet at ``path``, atomically."""
    from fabrivla_rl.data.atomic import atomic_write_bytes

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, _parquet_bytes(compact(frame)))
    return path


def _with_rollouts(episodes, buffer):
    """Episode rows with their plan item's ``rollout`` (its policy-noise seed), so that a row names its episode."""
    if len(episodes) and "rollout" not in episodes:
        rollouts = {item.item: item.rollout for item in buffer.plan()}
        episodes = episodes.assign(rollout=[rollouts.get(i, 0) for i in episodes["item"]])
    return episodes


def _flat(value):
    """A small array as stored: float32 if it holds floats (what the buffers keep; half the bytes), else a list."""
    flat = np.asarray(value).ravel()
    return flat.astype(np.float32) if flat.dtype.kind == "f" else flat.tolist()


def run_record(path: str | Path) -> dict | None:
    """The run settings an episode table was written with (``None``: a table from before they were kept)."""
    import pyarrow.parquet as pq

    raw = (pq.read_schema(path).metadata or {}).get(b"fabrivla_run")
    return None if raw is None else json.loads(raw)


def compact(frame):
    """``frame`` without timing columns and large arrays; small arrays flattened to lists (shapes in ``attrs``)."""
    shapes = {}
    keep = {}
    for column in frame.columns:
        if column in TIMING_COLUMNS:
            continue
        values = frame[column]
        first = values.iloc[0] if len(values) else None
        if isinstance(first, np.ndarray):
            if max(np.size(v) for v in values) > ARRAY_LIMIT:
                continue
            if len({np.shape(v) for v in values}) == 1:  # one shape: restored on reading; else (onsets) flat lists
                shapes[column] = list(first.shape)
            keep[column] = [_flat(v) for v in values]
        else:
            keep[column] = values.to_numpy()
    same_as = {}
    for column, other in SAME_AS.items():
        if column in keep and other in keep:
            keep[column] = [None if np.array_equal(a, b) else a for a, b in zip(keep[column], keep[other])]
            same_as[column] = other
    out = frame.__class__(keep)
    out.attrs.update(frame.attrs)
    out.attrs["shapes"] = shapes
    out.attrs["same_as"] = same_as
    return out


def read_table(path: str | Path):
    """A compact table as a DataFrame, its small arrays back in their shapes."""
    import pandas as pd
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    frame = table.to_pandas()
    metadata = table.schema.metadata or {}
    for column, other in json.loads(metadata.get(b"fabrivla_same_as", b"{}")).items():
        frame[column] = [b if a is None else a for a, b in zip(frame[column], frame[other])]
    shapes = json.loads(metadata.get(b"fabrivla_shapes", b"{}"))
    for column, shape in shapes.items():
        frame[column] = [np.asarray(v).reshape(shape) for v in frame[column]]
    return pd.DataFrame(frame)


def _parquet_bytes(frame) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    metadata = dict(table.schema.metadata or {})
    metadata.pop(b"pandas", None)  # pandas' own block records attrs and versions: not what the run holds
    metadata[b"fabrivla_shapes"] = json.dumps(frame.attrs.get("shapes", {}), sort_keys=True).encode()
    if frame.attrs.get("same_as"):
        metadata[b"fabrivla_same_as"] = json.dumps(frame.attrs["same_as"], sort_keys=True).encode()
    if "run" in frame.attrs:
        metadata[b"fabrivla_run"] = json.dumps(frame.attrs["run"], sort_keys=True).encode()
    table = table.replace_schema_metadata(metadata)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue().to_pybytes()
