"""Demonstration datasets and run buffers as LeRobot v3.0 datasets, for LeRobot's tools and the Hub.

A demonstration dataset becomes **one LeRobot frame per control step**: the state the expert
saw, the action the simulator executed (``action``, clipped) and the expert's raw one, the
reward, success and done after the step, and per camera the newest stored frame at or
before the step. Frames are stored every ``image_stride`` steps, so with a stride above 1
a frame repeats until the next one (``fabrivla.has_frame`` marks the steps that stored a new
one; the image feature's ``info`` in ``info.json`` says so): every step keeps its action,
which LeRobot's chunked policies need.

A run buffer becomes **one LeRobot frame per decision** (a policy query): the state it saw,
the executed chunk (``action``, ``(H_e, d)``), the thumbnail it saw, and every other
decision-table column (:mod:`fabrivla_rl.data.decision_table`) as ``fabrivla.<column>``,
JCAC's under ``fabrivla.jcac.<column>``; each episode row (:class:`~fabrivla_rl.data.run_buffer.EpisodeRow`)
goes into the episodes table as ``fabrivla.<field>``. Its ``fps`` is the decision rate
(control rate / H_e, rounded), so ``timestamp = frame_index / fps`` holds as LeRobot
assumes; the control step of each decision is ``fabrivla.step``.

``meta/fabrivla.json`` records the source's suite, task table and settings, so
:func:`~fabrivla_rl.data.lerobot.importer.import_lerobot` restores a demonstration dataset exactly.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np

from fabrivla_rl.data.decision_table import (
    COLUMNS,
    EXECUTED,
    MAX_RADIUS,
    MEAN_RADIUS,
    OBSERVED_STATE,
    PREFIX_SUCCESS,
    RADIUS,
    SCORE,
    SIGMA,
    TASK_INDEX,
    THUMBNAIL,
)
from fabrivla_rl.data.lerobot import layout
from fabrivla_rl.data.lerobot.writer import ImageColumn, LeRobotWriter
from fabrivla_rl.errors import DataError

#: Decision-table columns that are JCAC's (``fabrivla.jcac.<column>``); the others are ``fabrivla.<column>``.
JCAC_COLUMNS = (SIGMA, RADIUS, MAX_RADIUS, MEAN_RADIUS, SCORE)
#: Decision-table columns that become LeRobot's own features (or are the task), not ``fabrivla.*``.
_AS_LEROBOT = {OBSERVED_STATE: "observation.state", EXECUTED: "action", PREFIX_SUCCESS: "next.success"}


def decision_feature(column: str) -> str:
    """The LeRobot feature name of a decision-table column.

    Examples:
        >>> decision_feature("radius"), decision_feature("step"), decision_feature("executed")
        ('fabrivla.jcac.radius', 'fabrivla.step', 'action')
    """
    if column in _AS_LEROBOT:
        return _AS_LEROBOT[column]
    return f"fabrivla.jcac.{column}" if column in JCAC_COLUMNS else f"fabrivla.{column}"


def _version() -> str:
    from fabrivla_rl import __version__

    return __version__


def _fps(fps, suite: str, control_hz: float | None, per: int = 1) -> tuple[int, str]:
    if fps is not None:
        return int(fps), "given"
    rate = control_hz or layout.control_rate(suite)
    source = "suite" if rate else "default"
    return max(1, round((rate or layout.DEFAULT_FPS) / per)), source


def _spec_of(values: np.ndarray, info: dict | None = None) -> dict:
    shape = values.shape[1:] or (1,)
    return layout.spec(values.dtype.name, shape, info=info)


def _numpy(tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy()


def _write(writer: LeRobotWriter, episodes, meta: dict, card: str) -> dict:
    try:
        for columns, task, extra in episodes:
            writer.add_episode(columns, task=task, extra=extra)
        return writer.close(meta, card)
    except BaseException:
        writer.abort()
        raise


# -- demonstration datasets --------------------------------------------------------
def _demo_features(steps, frames, stride: int) -> dict:
    state, privileged = steps["observation", "state"], steps["privileged", "observation"]
    features = {"observation.state": _spec_of(_numpy(state))}
    if privileged.shape[-1]:
        features["observation.environment_state"] = _spec_of(_numpy(privileged))
    features |= {
        "action": _spec_of(_numpy(steps["action"])),
        "next.reward": layout.spec("float32", (1,)),
        "next.success": layout.spec("bool", (1,)),
        "next.done": layout.spec("bool", (1,)),
        "fabrivla.raw_action": _spec_of(_numpy(steps["raw_action"])),
        "fabrivla.truncated": layout.spec("bool", (1,)),
        "fabrivla.has_frame": layout.spec("bool", (1,)),
    }
    note = (
        f"the newest stored frame at or before the control step; frames were stored every {stride} steps, "
        "so a frame repeats until the next one (fabrivla.has_frame marks the steps that stored one)"
        if stride > 1
        else "the frame of the control step"
    )
    if "image" in frames.keys():
        for cam in frames["image"].keys():
            _, _, h, w = frames["image", cam].shape
            features[f"observation.images.{cam}"] = layout.image_spec(h, w, {"fabrivla.frames": note})
    return features


def _demo_episode(record, steps, frames, features: dict, instructions) -> tuple:
    terminated, truncated = steps["terminated"].reshape(-1), steps["truncated"].reshape(-1)
    columns = {
        "observation.state": _numpy(steps["observation", "state"]),
        "action": _numpy(steps["action"]),
        "next.reward": _numpy(steps["reward"]).reshape(-1),
        "next.success": _numpy(steps["success"]).reshape(-1),
        "next.done": _numpy(terminated | truncated),
        "fabrivla.raw_action": _numpy(steps["raw_action"]),
        "fabrivla.truncated": _numpy(truncated),
        "fabrivla.has_frame": _numpy(steps["has_frame"]),
    }
    if "observation.environment_state" in features:
        columns["observation.environment_state"] = _numpy(steps["privileged", "observation"])
    for key in features:
        if key.startswith("observation.images."):
            cam = key.removeprefix("observation.images.")
            if "image" not in frames.keys() or cam not in frames["image"].keys():
                raise DataError(f"episode {record.task}/{record.seed} has no frames of camera {cam}")
            columns[key] = ImageColumn(_numpy(frames["image", cam]), _numpy(steps["frame_index"]))
    extra = {
        "fabrivla.task": record.task,
        "fabrivla.seed": int(record.seed),
        "fabrivla.split": record.split,
        "fabrivla.episode": int(steps["episode"][0]),
        "fabrivla.success": bool(record.success),
        "fabrivla.first_success_step": -1 if record.first_success_step is None else int(record.first_success_step),
    }
    task = (instructions or {}).get(record.task, record.task)
    return columns, task, extra


def export_demo_dataset(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fps: int | None = None,
    control_hz: float | None = None,
    robot_type: str | None = None,
    instructions: dict[str, str] | None = None,
    repo_id: str | None = None,
    max_file_mb: float = layout.DATA_FILES_SIZE_IN_MB,
) -> dict:
    """Write the kept episodes of the demonstration dataset ``src`` as a LeRobot dataset at ``out``.

    ``fps``: default the suite's control rate, ``control_hz`` (its embodiment's), else the
    table :data:`~fabrivla_rl.data.lerobot.layout.CONTROL_RATES`, else
    :data:`~fabrivla_rl.data.lerobot.layout.DEFAULT_FPS`. ``instructions``: task name ->
    instruction, the LeRobot task strings (default: the task names). Returns ``info.json``.

    Examples:
        >>> from fabrivla_rl.envs import get_suite
        >>> info = export_demo_dataset("runs/demos", "runs/demos_lerobot", instructions=get_suite("mt50").instructions)
        >>> info["fps"], info["total_episodes"]
        (80, 10)
    """
    from fabrivla_rl.data.demo_dataset import DemoDataset

    data = DemoDataset(src)
    manifest = data.manifest()
    suite, settings = manifest["suite"], manifest["settings"]
    fps, fps_source = _fps(fps, suite, control_hz)
    episodes = data.episodes()
    first = next(episodes, None)
    if first is None:
        raise DataError(f"{src} holds no kept episodes")
    features = _demo_features(first[1], first[2], int(settings.get("image_stride", 1)))
    writer = LeRobotWriter(out, fps=fps, features=features, robot_type=robot_type, max_file_mb=max_file_mb)

    def rows():
        for record, steps, frames in itertools.chain([first], episodes):
            yield _demo_episode(record, steps, frames, features, instructions)

    meta = {
        "kind": "demo_dataset",
        "frames": "one LeRobot frame per control step",
        "source": str(Path(src).resolve()),
        "suite": suite,
        "tasks": manifest["tasks"],
        "settings": settings,
        "fps_source": fps_source,
        "repo_id": repo_id,
        "exported_by": f"fabrivla_rl {_version()}",
    }
    card = f"Scripted-expert demonstrations of the {suite} suite, exported by fabrivla-rl (one frame per control step)."
    return _write(writer, rows(), meta, _card_text(card, repo_id))


# -- run buffers ---------------------------------------------------------------------
def _run_features(table) -> dict:
    features = {}
    for column in COLUMNS:
        if column in (TASK_INDEX, THUMBNAIL) or column not in table.keys():
            continue
        values = _numpy(table[column])
        if values.size == 0:  # a column the run had no source for ((N, 0): no constraint monitor, ...)
            continue
        features[decision_feature(column)] = _spec_of(values)
    features["next.done"] = layout.spec("bool", (1,))
    if THUMBNAIL in table.keys():
        for cam in table[THUMBNAIL].keys():
            _, _, h, w = table[THUMBNAIL, cam].shape
            note = f"the frame the policy saw at this decision, downscaled to {h}x{w} (the run's thumbnail)"
            features[f"observation.images.{cam}"] = layout.image_spec(h, w, {"fabrivla.frames": note})
    return features


def _run_episode(row, table, features: dict, instructions) -> tuple:
    from dataclasses import asdict

    n = len(table)
    columns = {}
    for column in COLUMNS:
        key = decision_feature(column)
        if key in features:
            columns[key] = _numpy(table[column])
    columns["next.done"] = np.arange(n) == n - 1
    for key in features:
        if key.startswith("observation.images."):
            cam = key.removeprefix("observation.images.")
            if THUMBNAIL not in table.keys() or cam not in table[THUMBNAIL].keys():
                raise DataError(f"episode {row.item} has no thumbnails of camera {cam}")
            columns[key] = ImageColumn(_numpy(table[THUMBNAIL, cam]), np.arange(n))
    extra = {f"fabrivla.{name}": value for name, value in asdict(row).items()}
    return columns, (instructions or {}).get(row.task, row.task), extra


def export_run_buffer(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fps: int | None = None,
    control_hz: float | None = None,
    robot_type: str | None = None,
    instructions: dict[str, str] | None = None,
    repo_id: str | None = None,
    max_file_mb: float = layout.DATA_FILES_SIZE_IN_MB,
) -> dict:
    """Write the decisions of the run buffer ``src`` as a LeRobot dataset at ``out`` (one frame per decision).

    ``fps``: default the decision rate, the suite's control rate (as for
    :func:`export_demo_dataset`) over the run's H_e, rounded.
    Episodes without decisions (failed before the first query) are left out and listed in
    ``meta/fabrivla.json``. Returns ``info.json``.

    Examples:
        >>> info = export_run_buffer("runs/collect_demo", "runs/collect_demo_lerobot")
        >>> "fabrivla.jcac.radius" in info["features"], info["total_frames"]
        (True, 412)
    """
    from fabrivla_rl.data.run_buffer import RunBuffer

    run = RunBuffer(src)
    record = run.record()
    suite, settings = record["suite"], record["settings"]
    fps, fps_source = _fps(fps, suite, control_hz, per=int(settings.get("n_exec") or 1))
    rows = run.episode_rows()
    kept = [r for r in rows if r.decisions]
    if not kept:
        raise DataError(f"{src} holds no decisions")
    tables = ((r, run.episode_decisions(r.item).to_tensordict()) for r in kept)
    first = next(tables)
    features = _run_features(first[1])
    writer = LeRobotWriter(out, fps=fps, features=features, robot_type=robot_type, max_file_mb=max_file_mb)

    def episodes():
        for row, table in itertools.chain([first], tables):
            yield _run_episode(row, table, features, instructions)

    meta = {
        "kind": "run_buffer",
        "frames": "one LeRobot frame per decision",
        "source": str(Path(src).resolve()),
        "suite": suite,
        "tasks": record["tasks"],
        "conditions": record["conditions"],
        "settings": settings,
        "fps_source": fps_source,
        "skipped_items": [r.item for r in rows if not r.decisions],
        "repo_id": repo_id,
        "exported_by": f"fabrivla_rl {_version()}",
    }
    card = f"A closed-loop run on the {suite} suite with JCAC radii, exported by fabrivla-rl (one frame per decision)."
    return _write(writer, episodes(), meta, _card_text(card, repo_id))


def _card_text(text: str, repo_id: str | None) -> str:
    return f"# {repo_id}\n\n{text}" if repo_id else text


def source_kind(src: str | os.PathLike) -> str:
    """``"demo_dataset"`` or ``"run_buffer"``, by the files in ``src``; else a :class:`DataError`."""
    root = Path(src)
    if (root / "manifest.json").is_file():
        return "demo_dataset"
    if (root / "run.json").is_file():
        return "run_buffer"
    what = "does not exist" if not root.exists() else "is neither a demonstration dataset nor a run buffer"
    raise DataError(f"{root} {what} (no manifest.json or run.json)")


def export_lerobot(src: str | os.PathLike, out: str | os.PathLike, **options) -> dict:
    """:func:`export_demo_dataset` or :func:`export_run_buffer`, whichever ``src`` is.

    Examples:
        >>> export_lerobot("runs/demos", "runs/demos_lerobot", fps=20, repo_id="me/demos")["fps"]
        20
    """
    kind = source_kind(src)
    return (export_demo_dataset if kind == "demo_dataset" else export_run_buffer)(src, out, **options)
