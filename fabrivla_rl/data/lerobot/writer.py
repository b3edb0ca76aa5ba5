"""Writing a LeRobot v3.0 dataset, episode by episode, into a directory that appears whole.

Both exporters hand episodes to :class:`LeRobotWriter` as columns; it adds LeRobot's own
columns (``timestamp = frame_index / fps``, ``frame_index`` from 0 per episode, ``index``
global, ``episode_index``, ``task_index``), writes the data files (whole episodes per file,
a new file once one holds about ``data_files_size_in_mb``), then the episodes table, the
task table, ``stats.json``, ``info.json`` and a dataset card. Everything goes into a
temporary sibling that is renamed into place at :meth:`LeRobotWriter.close`, so an
interrupted export leaves no half dataset.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fabrivla_rl.data.lerobot import layout
from fabrivla_rl.data.lerobot.images import encode_png
from fabrivla_rl.data.lerobot.stats import ImageStats, as_json, vector_stats
from fabrivla_rl.errors import DataError


@dataclass
class ImageColumn:
    """One camera of an episode: ``frames`` ``uint8 (F, 3, H, W)`` and, per LeRobot frame, the
    index of the frame it shows (``index``, ``(T,)``): a stored frame can stand for several."""

    frames: np.ndarray
    index: np.ndarray


def _prepare_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DataError(f"{out} exists and is not empty; give a new output directory")


class LeRobotWriter:
    """Collects episodes and writes them as one LeRobot v3.0 dataset at ``out``.

    ``features``: the per-frame features (LeRobot's defaults are added); numeric columns are
    ``(T, *shape)`` arrays, image columns :class:`ImageColumn`. ``max_file_mb``: the data-file
    size limit (LeRobot's default 100 MB).

    Examples:
        >>> w = LeRobotWriter("runs/lr", fps=10, features={"action": layout.spec("float32", (2,))})
        >>> w.add_episode({"action": np.zeros((5, 2), np.float32)}, task="reach the goal")
        >>> w.close({"kind": "example"})["total_frames"]
        5
    """

    def __init__(
        self,
        out,
        *,
        fps: int,
        features: dict[str, dict],
        robot_type: str | None = None,
        max_file_mb: float = layout.DATA_FILES_SIZE_IN_MB,
        chunks_size: int = layout.CHUNKS_SIZE,
    ):
        if int(fps) != fps or fps <= 0:
            raise DataError(f"fps must be a positive integer (LeRobot's info.json), got {fps}")
        clash = sorted(set(features) & set(layout.DEFAULT_FEATURES))
        if clash:
            raise DataError(f"features {clash} are LeRobot's own columns")
        self.out = Path(out)
        _prepare_out(self.out)
        self.fps, self.robot_type = int(fps), robot_type
        self.features = {**features, **layout.DEFAULT_FEATURES}
        self.max_bytes, self.chunks_size = max_file_mb * 2**20, int(chunks_size)
        self.tmp = self.out.parent / f".tmp-{self.out.name}-{uuid.uuid4().hex}"
        self.tmp.mkdir(parents=True)
        self.tasks: dict[str, int] = {}
        self.episodes: list[dict] = []
        self.frames = 0
        self._numeric: dict[str, list[np.ndarray]] = {k: [] for k, f in self.features.items() if f["dtype"] != "image"}
        self._images = {k: ImageStats() for k, f in self.features.items() if f["dtype"] == "image"}
        self._writer = None
        self._file = (0, 0)
        self._file_bytes = 0
        self._schema = None

    # -- episodes ----------------------------------------------------------------
    def add_episode(self, columns: dict, *, task: str, extra: dict | None = None) -> int:
        """Append one episode (every declared feature in ``columns``); returns its ``episode_index``.

        ``extra``: per-episode columns for the episodes table (plain values, one per episode).
        """
        missing = sorted(set(self.features) - set(layout.DEFAULT_FEATURES) - set(columns))
        if missing:
            raise DataError(f"episode lacks the features {missing}")
        first = next(iter(columns.values()))
        length = len(first.index if isinstance(first, ImageColumn) else first)
        if length == 0:
            raise DataError("cannot write an episode without frames")
        episode_index = len(self.episodes)
        task_index = self.tasks.setdefault(task, len(self.tasks))
        frame_index = np.arange(length)
        columns = dict(columns) | {
            "timestamp": (frame_index / self.fps).astype(np.float32),
            "frame_index": frame_index,
            "episode_index": np.full(length, episode_index),
            "index": np.arange(self.frames, self.frames + length),
            "task_index": np.full(length, task_index),
        }
        arrays, episode_stats = {}, {}
        for key, ft in self.features.items():
            value = columns[key]
            if ft["dtype"] == "image":
                arrays[key], stats = self._image_column(key, ft, value, length)
            else:
                value = np.asarray(value).reshape(length, *ft["shape"]).astype(ft["dtype"], copy=False)
                arrays[key], stats = layout.to_arrow(value, ft), vector_stats(value)
                self._numeric[key].append(value)
            episode_stats[key] = stats
        self._write_table(arrays)
        row = {
            "episode_index": episode_index,
            "tasks": [task],
            "length": length,
            "data/chunk_index": self._file[0],
            "data/file_index": self._file[1],
            "dataset_from_index": self.frames,
            "dataset_to_index": self.frames + length,
            **(extra or {}),
            "meta/episodes/chunk_index": 0,
            "meta/episodes/file_index": 0,
        }
        for key, stats in episode_stats.items():
            for name, value in stats.items():
                row[f"stats/{key}/{name}"] = np.asarray(value).tolist()
        self.episodes.append(row)
        self.frames += length
        return episode_index

    def _image_column(self, key: str, ft: dict, column: ImageColumn, length: int):
        import pyarrow as pa

        frames, index = np.asarray(column.frames), np.asarray(column.index).reshape(-1)
        h, w, _ = layout.image_hw(key, ft)
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != (3, h, w):
            raise DataError(
                f"{key}: frames of shape {tuple(frames.shape)} ({frames.dtype}), declared (3, {h}, {w}) uint8"
            )
        if len(index) != length or (length and (index.min() < 0 or index.max() >= len(frames))):
            raise DataError(f"{key}: frame indices do not fit {len(frames)} frames")
        encoded = [encode_png(f) for f in frames]
        weights = np.bincount(index, minlength=len(frames))
        self._images[key].add(frames, weights)
        episode = ImageStats()
        episode.add(frames, weights)
        names = [f"frame-{i:06d}.png" for i in range(length)]
        cells = pa.StructArray.from_arrays(
            [pa.array([encoded[i] for i in index], pa.binary()), pa.array(names, pa.string())], names=["bytes", "path"]
        )
        return cells, episode.result()

    def _write_table(self, arrays: dict) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table(arrays)
        if self._schema is None:
            metadata = {"huggingface": json.dumps({"info": {"features": layout.hf_features(self.features)}})}
            self._schema = table.schema.with_metadata(metadata)
        table = table.cast(self._schema)
        if self._writer is not None and self._file_bytes + table.nbytes > self.max_bytes:
            self._writer.close()
            self._writer = None
            self._file = layout.next_file(*self._file, self.chunks_size)
        if self._writer is None:
            path = self.tmp / layout.data_path(*self._file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(path, self._schema, compression="snappy")
            self._file_bytes = 0
        self._writer.write_table(table)
        self._file_bytes += table.nbytes

    # -- the dataset -------------------------------------------------------------
    def close(self, fabrivla: dict, card: str = "") -> dict:
        """Write the metadata and move the dataset into place; returns ``info.json``.

        ``fabrivla``: what :data:`~fabrivla_rl.data.lerobot.layout.FABRIVLA_META` records;
        ``card``: text for the dataset card (``README.md``).
        """
        import pandas as pd
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not self.episodes:
            self.abort()
            raise DataError("nothing to export: the source holds no episodes with frames")
        self._writer.close()
        path = self.tmp / layout.EPISODES_PATH.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(self.episodes), path, compression="snappy")
        tasks = pd.DataFrame({"task_index": list(self.tasks.values())}, index=pd.Index(list(self.tasks), name="task"))
        tasks.to_parquet(self.tmp / layout.TASKS_PATH)
        stats = {k: vector_stats(np.concatenate(v)) for k, v in self._numeric.items()}
        stats |= {k: s.result() for k, s in self._images.items()}
        layout.write_json(self.tmp / layout.STATS_PATH, as_json({k: stats[k] for k in self.features}))
        info = {
            "codebase_version": layout.CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "total_episodes": len(self.episodes),
            "total_frames": self.frames,
            "total_tasks": len(self.tasks),
            "chunks_size": self.chunks_size,
            "data_files_size_in_mb": max(1, round(self.max_bytes / 2**20)),
            "video_files_size_in_mb": layout.VIDEO_FILES_SIZE_IN_MB,
            "fps": self.fps,
            "splits": {"train": f"0:{len(self.episodes)}"},
            "data_path": layout.DATA_PATH,
            "video_path": None,
            "features": self.features,
        }
        layout.write_json(self.tmp / layout.INFO_PATH, info)
        layout.write_json(self.tmp / layout.FABRIVLA_META, fabrivla)
        (self.tmp / "README.md").write_text(_card(info, card))
        if self.out.exists():
            self.out.rmdir()  # empty (checked at the start)
        os.replace(self.tmp, self.out)
        return info

    def abort(self) -> None:
        """Drop what was written (the output directory is left untouched)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        shutil.rmtree(self.tmp, ignore_errors=True)


def _card(info: dict, text: str) -> str:
    """A Hugging Face dataset card in the form LeRobot writes (tags, ``data/*/*.parquet``)."""
    header = (
        "---\ntask_categories:\n- robotics\ntags:\n- LeRobot\n- fabrivla-rl\nconfigs:\n"
        "- config_name: default\n  data_files: data/*/*.parquet\n---\n\n"
    )
    structure = json.dumps({k: v for k, v in info.items() if k != "features"}, indent=4)
    return f"{header}{text}\n\n## Dataset structure\n\n[meta/info.json](meta/info.json):\n\n```json\n{structure}\n```\n"
