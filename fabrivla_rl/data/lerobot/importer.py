"""A LeRobot v3.0 dataset (anyone's) as a demonstration dataset, so training and JCAC read it unchanged.

Each LeRobot episode becomes one kept episode of a :class:`~fabrivla_rl.data.demo_dataset.DemoDataset`,
each LeRobot frame one control step. A **key map** says which LeRobot feature is which of
ours; the defaults are LeRobot's conventional names:

=================================  ==============  ===========================================
LeRobot feature                    maps to         in the demonstration dataset
=================================  ==============  ===========================================
``observation.state``              ``state``       ``steps["observation", "state"]``
``action``                         ``action``      ``steps["action"]`` (the training target)
``observation.images.<cam>``       ``<cam>``       ``frames["image", <cam>]``, uint8 (3, N, N)
``observation.environment_state``  ``privileged``  ``steps["privileged", "observation"]``
``next.reward``                    ``reward``      ``steps["reward"]``
``next.success``                   ``success``     ``steps["success"]``
``next.done``                      ``done``        ``steps["terminated"]``
``fabrivla.raw_action``            ``raw_action``  ``steps["raw_action"]`` (else = ``action``)
=================================  ==============  ===========================================

Camera names must be the ones the policy is configured with (the suite's cameras, e.g.
``observation.images.front=corner2`` for MT50); once any camera is mapped, only mapped ones
are imported. What the source lacks is filled in: no privileged observation (width 0), reward
NaN, no ``next.success``: the episode counts as a successful demonstration ending at its last
frame, no ``next.done``: it terminates at its last frame. Ids the source has no notion of are
synthesised: the layout id (``seed``) and ``episode`` are the LeRobot ``episode_index``.

Task strings (``meta/tasks.parquet``) are resolved to the suite's task table, because
training and JCAC look the instruction up by task name: a string that is a task name or
exactly one task's instruction maps to it; others need a task map entry ``STRING=TASK``.
The dataset's frames are decoded from the ``image`` features (PNG/JPEG bytes or files);
``video`` features are not decoded. A dataset written by
:func:`~fabrivla_rl.data.lerobot.export.export_demo_dataset` comes back exactly (its
``meta/fabrivla.json`` and ``fabrivla.*`` columns carry tasks, seeds, splits, settings and
which steps stored a frame).
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from fabrivla_rl.data.lerobot import layout
from fabrivla_rl.data.lerobot.images import decode_cell
from fabrivla_rl.errors import ConfigurationError, DataError

#: What a numeric LeRobot feature can map to (an image feature maps to a camera name).
STEP_TARGETS = ("state", "action", "raw_action", "privileged", "reward", "success", "done")
#: LeRobot feature -> target, used for every feature the key map does not name.
DEFAULT_KEY_MAP = {
    "observation.state": "state",
    "action": "action",
    "fabrivla.raw_action": "raw_action",
    "observation.environment_state": "privileged",
    "next.reward": "reward",
    "next.success": "success",
    "next.done": "done",
}
_INTERNAL = ("fabrivla.has_frame", "fabrivla.truncated")  # read when present, never mapped
_IMAGE_DTYPES = ("image", "video")


def parse_key_map(entries: Iterable[str]) -> dict[str, str]:
    """``["observation.images.front=corner2", ...]`` -> ``{"observation.images.front": "corner2"}``.

    Examples:
        >>> parse_key_map(["observation.images.front=corner2", "observation.state=state"])
        {'observation.images.front': 'corner2', 'observation.state': 'state'}
    """
    out = {}
    for entry in entries:
        key, sep, name = (s.strip() for s in entry.partition("="))
        if not sep or not key or not name:
            raise ConfigurationError(f"key map entry {entry!r}: write LEROBOT_KEY=NAME, e.g. observation.state=state")
        if key in out:
            raise ConfigurationError(f"key map names {key} twice")
        out[key] = name
    return out


def resolve_key_map(features: Mapping[str, dict], key_map: Mapping[str, str] | None, src) -> dict[str, str]:
    """The full map LeRobot feature -> target: ``key_map`` checked against ``features``, then the defaults."""
    key_map = dict(key_map or {})
    listed = ", ".join(k for k in features if k not in layout.DEFAULT_FEATURES)
    for key, name in key_map.items():
        if key not in features:
            raise ConfigurationError(f"key map: {key} is not a feature of {src} (it has: {listed})")
        dtype = features[key]["dtype"]
        if dtype == "video":
            raise DataError(f"{key} is a video feature; only image features are imported (videos are not decoded)")
        if dtype == "image" and name in STEP_TARGETS:
            raise ConfigurationError(f"key map '{key}={name}': {key} is an image; map it to a camera name")
        if dtype != "image" and name not in STEP_TARGETS:
            raise ConfigurationError(
                f"key map '{key}={name}': a numeric feature maps to one of {', '.join(STEP_TARGETS)} "
                "(image features map to camera names)"
            )
    cameras_given = any(features[k]["dtype"] == "image" for k in key_map)
    taken = set(key_map.values())
    for key, ft in features.items():
        if key in key_map or key in layout.DEFAULT_FEATURES:
            continue
        if ft["dtype"] == "image" and not cameras_given:
            name = key.removeprefix("observation.images.").rsplit(".", 1)[-1]
        elif ft["dtype"] not in _IMAGE_DTYPES and DEFAULT_KEY_MAP.get(key) not in (None, *taken):
            name = DEFAULT_KEY_MAP[key]
        else:
            continue
        if name not in taken:
            key_map[key] = name
            taken.add(name)
    names = list(key_map.values())
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigurationError(f"key map: several features map to {', '.join(twice)}")
    for needed in ("state", "action"):
        if needed not in names:
            raise ConfigurationError(f"no feature maps to {needed}; name one with KEY={needed} (features: {listed})")
    if not any(features[k]["dtype"] == "image" for k in key_map):
        videos = [k for k, f in features.items() if f["dtype"] == "video"]
        why = f" (its cameras {', '.join(videos)} are videos, which are not decoded)" if videos else ""
        raise DataError(f"{src} has no image feature to import{why}; training and JCAC need frames")
    return key_map


# -- reading ---------------------------------------------------------------------------
def _task_strings(root: Path) -> dict[int, str]:
    import pandas as pd

    path = root / layout.TASKS_PATH
    if not path.is_file():
        raise DataError(f"{root} has no {layout.TASKS_PATH}")
    frame = pd.read_parquet(path)
    strings = frame["task"].tolist() if "task" in frame.columns else [str(t) for t in frame.index]
    return {int(i): s for i, s in zip(frame["task_index"].tolist(), strings)}


def _episode_table(root: Path) -> dict[int, dict]:
    """LeRobot episode_index -> its row of the episodes table (``{}`` without one)."""
    import pyarrow.parquet as pq

    rows = {}
    for path in sorted((root / "meta" / "episodes").glob("*/*.parquet")):
        table = pq.read_table(path)
        keep = [c for c in table.column_names if not c.startswith("stats/")]
        for row in table.select(keep).to_pylist():
            rows[int(row["episode_index"])] = row
    return rows


def resolve_tasks(
    strings: Iterable[str], tasks: Sequence[str], instructions: Mapping[str, str] | None, task_map: Mapping[str, str]
) -> dict[str, str]:
    """LeRobot task string -> task of the suite's table (name, unique instruction or ``task_map``)."""
    by_instruction: dict[str, list[str]] = {}
    for task, text in (instructions or {}).items():
        by_instruction.setdefault(text, []).append(task)
    out = {}
    for text in strings:
        task = task_map.get(text)
        if task is None and text in tasks:
            task = text
        if task is None and len(by_instruction.get(text, ())) == 1:
            task = by_instruction[text][0]
        if task is None:
            raise ConfigurationError(
                f"LeRobot task {text!r} is neither a task nor an instruction of the suite; "
                f"map it with a task map entry '{text}=TASK'"
            )
        if task not in tasks:
            raise ConfigurationError(f"task map: {task!r} is not a task of the suite")
        out[text] = task
    return out


def _data_files(root: Path) -> list[Path]:
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise DataError(f"{root} has no data files (data/*/*.parquet)")
    return files


def _frames_of(cells: list, key: str, feature: dict, root: Path, size: int | None) -> np.ndarray:
    h, w, _ = layout.image_hw(key, feature)
    out = []
    for cell in cells:
        frame = decode_cell(cell, root, key)
        if frame.shape[1:] != (h, w):
            raise DataError(
                f"image size mismatch: a frame of {key} is {frame.shape[1]}x{frame.shape[2]}, "
                f"{layout.INFO_PATH} declares {h}x{w}"
            )
        if size is not None and (h, w) != (size, size):
            frame = decode_cell(cell, root, key, size)
        out.append(frame)
    return np.stack(out)


class _Episodes:
    """The selected LeRobot episodes, in dataset order, as numpy columns (one data file at a time)."""

    def __init__(self, root: Path, features: dict, key_map: dict, episodes: set[int] | None):
        self.root, self.features, self.key_map, self.wanted = root, features, key_map, episodes
        self.columns = [*key_map, "episode_index", "frame_index", "task_index"]
        self.columns += [k for k in _INTERNAL if k in features]

    def __iter__(self):
        import pyarrow.parquet as pq

        seen = set()
        for path in _data_files(self.root):
            names = pq.read_schema(path).names
            missing = [c for c in self.columns if c not in names]
            if missing:
                raise DataError(f"{path} lacks the columns {missing} that {layout.INFO_PATH} declares")
            table = pq.read_table(path, columns=self.columns)
            index = layout.from_arrow(table["episode_index"], layout.DEFAULT_FEATURES["episode_index"], "episode_index")
            index = index.reshape(-1)
            order = list(dict.fromkeys(index.tolist()))
            for episode in order:
                if episode in seen:
                    raise DataError(f"episode {episode} is split over several data files")
                seen.add(episode)
                if self.wanted is not None and episode not in self.wanted:
                    continue
                rows = np.flatnonzero(index == episode)
                yield episode, table.take(rows)


def _numeric(table, key: str, feature: dict) -> np.ndarray:
    values = layout.from_arrow(table[key], feature, key)
    return values.reshape(len(values), -1)


def import_lerobot(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    suite: str,
    tasks: Sequence[str],
    instructions: Mapping[str, str] | None = None,
    key_map: Mapping[str, str] | None = None,
    task_map: Mapping[str, str] | None = None,
    image_size: int | None = None,
    image_stride: int | None = None,
    episodes: Iterable[int] | None = None,
    split: str = "train",
    state_dim: int | None = None,
    action_dim: int | None = None,
) -> dict:
    """Write the LeRobot v3.0 dataset ``src`` as a demonstration dataset at ``out``; returns a summary.

    ``suite``: the suite reference the dataset is recorded under; ``tasks`` and
    ``instructions``: its task table and instructions (the import resolves task strings to
    them). ``key_map``: LeRobot feature -> target (module docstring; defaults for the rest).
    ``image_size``: resize frames to ``N x N`` (default: keep them; they must be square).
    ``image_stride``: keep a frame every N steps (default: the source's own choice, else
    every step). ``episodes``: the LeRobot episode indices to import (default all), e.g. to
    split one dataset into JCAC's four splits. ``state_dim``/``action_dim``: the widths
    the suite's policies expect (checked when given).

    Examples:
        >>> from fabrivla_rl.envs import get_suite
        >>> mt50 = get_suite("mt50")
        >>> import_lerobot("lerobot_metaworld", "runs/imported", suite="mt50", tasks=mt50.tasks,
        ...                instructions=mt50.instructions, key_map={"observation.image": "corner2"},
        ...                image_size=224)["episodes"]
        50
    """
    import torch
    from tensordict import TensorDict

    from fabrivla_rl.data.demo_dataset import DemoDataset, EpisodeRecord

    root, out = Path(src), Path(out)
    if not root.is_dir():
        raise DataError(f"{root} does not exist or is not a directory")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DataError(f"{out} exists and is not empty; give a new output directory")
    if image_size is not None and image_size < 1:
        raise ConfigurationError(f"image size must be >= 1, got {image_size}")
    if image_stride is not None and image_stride < 1:
        raise ConfigurationError(f"image stride must be >= 1, got {image_stride}")
    info = layout.read_info(root)
    features = info["features"]
    key_map = resolve_key_map(features, key_map, root)
    target = {name: key for key, name in key_map.items() if features[key]["dtype"] != "image"}
    cameras = {key: name for key, name in key_map.items() if features[key]["dtype"] == "image"}
    _check_shapes(features, target, state_dim, action_dim)
    size = _image_size(features, cameras, image_size)
    ours = _fabrivla_meta(root)
    task_strings = _task_strings(root)
    rows_of = _episode_table(root)
    wanted = None if episodes is None else {int(e) for e in episodes}

    def to_task(text: str) -> str:
        return resolve_tasks([text], tasks, instructions, dict(task_map or {}))[text]

    tmp = out.parent / f".tmp-{out.name}-{uuid.uuid4().hex}"
    counts: dict[str, int] = {}
    frames_total = 0
    try:
        data = DemoDataset(tmp)
        settings = _settings(ours, suite, split, cameras, size, image_stride, info, root, key_map)
        data.init(settings, suite, list(tasks))
        done = set()
        for episode, part in _Episodes(root, features, key_map, wanted):
            frame_index = layout.from_arrow(part["frame_index"], layout.DEFAULT_FEATURES["frame_index"], "frame_index")
            order = np.argsort(frame_index.reshape(-1), kind="stable")
            part = part.take(order)
            length = len(part)
            if not np.array_equal(frame_index.reshape(-1)[order], np.arange(length)):
                raise DataError(f"episode {episode}: frame_index does not run 0..{length - 1}")
            row = rows_of.get(episode, {})
            if row and int(row.get("length", length)) != length:
                raise DataError(f"episode {episode}: the episodes table says {row['length']} frames, the data {length}")
            task = _episode_task(episode, part, row, task_strings, to_task, tasks)
            seed = int(row.get("fabrivla.seed", episode))
            if (task, seed) in done:
                raise DataError(f"two episodes map to task {task}, seed {seed}")
            done.add((task, seed))
            has_frame = _has_frame(part, image_stride, length)
            steps = _steps(part, features, target, has_frame, length)
            first = int(steps["success"].reshape(-1).nonzero()[0][0]) if steps["success"].any() else None
            steps |= {
                "step": np.arange(length),
                "seed": np.full(length, seed),
                "episode": np.full(length, int(row.get("fabrivla.episode", episode))),
                "task_index": np.full(length, list(tasks).index(task)),
                "frame_index": np.cumsum(has_frame) - 1,
                "has_frame": has_frame,
            }
            images = {
                name: _frames_of(part[key].take(np.flatnonzero(has_frame)).to_pylist(), key, features[key], root, size)
                for key, name in cameras.items()
            }
            steps_td = TensorDict(
                {
                    "observation": {"state": torch.from_numpy(steps.pop("state"))},
                    "privileged": {"observation": torch.from_numpy(steps.pop("privileged"))},
                    **{k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in steps.items()},
                },
                batch_size=[length],
            )
            frame_steps = torch.from_numpy(np.flatnonzero(has_frame))
            frames_td = TensorDict(
                {"step": frame_steps, "image": {c: torch.from_numpy(f) for c, f in images.items()}},
                batch_size=[len(frame_steps)],
            )
            record = EpisodeRecord(
                task=task,
                seed=seed,
                split=str(row.get("fabrivla.split", split)),
                success=first is not None,
                length=length,
                first_success_step=first,
                kept=True,
            )
            data.write_episode(record, steps_td, frames_td)
            counts[task] = counts.get(task, 0) + 1
            frames_total += length
        if not counts:
            raise DataError(f"{root}: none of the selected episodes is in the data")
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {
        "episodes": sum(counts.values()),
        "frames": frames_total,
        "tasks": counts,
        "cameras": list(cameras.values()),
        "image_size": size,
        "key_map": key_map,
        "fps": info["fps"],
    }


def _fabrivla_meta(root: Path) -> dict | None:
    path = root / layout.FABRIVLA_META
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
    except ValueError:
        return None
    return meta if meta.get("kind") == "demo_dataset" else None


def _check_shapes(features: dict, target: dict, state_dim, action_dim) -> None:
    for name, key in target.items():
        shape = list(features[key]["shape"])
        if name in ("reward", "success", "done") and shape != [1]:
            raise DataError(f"{key} maps to {name} but has shape {shape}; it needs shape [1]")
        if name in ("state", "action", "raw_action", "privileged") and len(shape) != 1:
            raise DataError(f"{key} maps to {name} but has shape {shape}; it needs one dimension")
    for name, width in (("state", state_dim), ("action", action_dim), ("raw_action", action_dim)):
        key = target.get(name)
        if width is not None and key is not None and list(features[key]["shape"]) != [width]:
            raise DataError(
                f"shape mismatch: {key} has shape {list(features[key]['shape'])}, the suite's {name} has {width} "
                f"entries (map another feature with KEY={name})"
            )


def _image_size(features: dict, cameras: dict, image_size: int | None) -> int:
    sizes = {key: layout.image_hw(key, features[key])[:2] for key in cameras}
    if image_size is not None:
        return int(image_size)
    shapes = set(sizes.values())
    if len(shapes) > 1 or next(iter(shapes))[0] != next(iter(shapes))[1]:
        listed = ", ".join(f"{k} {h}x{w}" for k, (h, w) in sizes.items())
        raise ConfigurationError(f"frames must be square and of one size ({listed}); give an image size to resize them")
    return int(next(iter(shapes))[0])


def _settings(ours, suite, split, cameras, size, image_stride, info, root, key_map) -> dict:
    source = {
        "format": "lerobot",
        "codebase_version": info["codebase_version"],
        "path": str(root.resolve()),
        "fps": info["fps"],
        "robot_type": info.get("robot_type"),
        "key_map": dict(key_map),
    }
    base = dict(ours["settings"]) if ours else {"split": split, "keep_failed": True}
    base |= {"suite": suite, "cameras": list(cameras.values()), "image_size": size, "imported_from": source}
    if image_stride is not None or not ours:
        base["image_stride"] = image_stride or 1
    return base


def _episode_task(episode: int, part, row: dict, strings: dict, to_task, tasks) -> str:
    if "fabrivla.task" in row:
        if row["fabrivla.task"] not in tasks:
            raise ConfigurationError(f"episode {episode}: task {row['fabrivla.task']!r} is not a task of the suite")
        return row["fabrivla.task"]
    values = layout.from_arrow(part["task_index"], layout.DEFAULT_FEATURES["task_index"], "task_index")
    index = set(values.reshape(-1).tolist())
    if len(index) != 1:
        raise DataError(f"episode {episode} has several tasks; a demonstration episode has one")
    i = index.pop()
    if i not in strings:
        raise DataError(f"episode {episode}: task_index {i} is not in {layout.TASKS_PATH}")
    return to_task(strings[i])


def _has_frame(part, image_stride: int | None, length: int) -> np.ndarray:
    if image_stride is not None:
        return np.arange(length) % image_stride == 0
    if "fabrivla.has_frame" in part.column_names:
        flags = layout.from_arrow(part["fabrivla.has_frame"], layout.spec("bool", (1,)), "fabrivla.has_frame")
        flags = flags.reshape(-1).copy()
        flags[0] = True  # the first step always shows a frame
        return flags
    return np.ones(length, dtype=bool)


def _steps(part, features: dict, target: dict, has_frame: np.ndarray, length: int) -> dict:
    def get(name, dtype):
        key = target.get(name)
        return None if key is None else _numeric(part, key, features[key]).astype(dtype)

    state, action = get("state", np.float32), get("action", np.float32)
    raw = get("raw_action", np.float32)
    privileged = get("privileged", np.float32)
    reward, success, done = get("reward", np.float32), get("success", bool), get("done", bool)
    if "fabrivla.truncated" in part.column_names:
        truncated = _numeric(part, "fabrivla.truncated", layout.spec("bool", (1,))).astype(bool)
    else:
        truncated = np.zeros((length, 1), bool)
    last = (np.arange(length) == length - 1)[:, None]
    if done is None:
        done = last
    if success is None:  # a demonstration: successful, ending at its last frame
        success = last
    return {
        "state": state,
        "privileged": np.zeros((length, 0), np.float32) if privileged is None else privileged,
        "raw_action": action.copy() if raw is None else raw,
        "action": action,
        "reward": np.full((length, 1), np.nan, np.float32) if reward is None else reward,
        "success": success,
        "terminated": done & ~truncated,
        "truncated": truncated,
    }
