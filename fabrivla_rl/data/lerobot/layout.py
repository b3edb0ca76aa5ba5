"""The LeRobot v3.0 dataset layout: paths, ``info.json``, feature specs and their Arrow columns.

One place for the format, so the exporter and the importer cannot disagree about it. Read
from LeRobot's own source (huggingface/lerobot at commit 7427f31801f9, August 2026):

- ``src/lerobot/datasets/dataset_metadata.py``: ``CODEBASE_VERSION = "v3.0"``, how the
  episodes table is written (``episode_index``, ``tasks``, ``length``, ``data/chunk_index``,
  ``data/file_index``, ``dataset_from_index``, ``dataset_to_index``,
  ``meta/episodes/chunk_index``, ``meta/episodes/file_index``, ``stats/<feature>/<stat>``)
  and the task table (a pandas frame indexed by the task string, column ``task_index``);
- ``src/lerobot/datasets/utils.py``: ``INFO_PATH``, ``STATS_PATH``, ``DEFAULT_TASKS_PATH``,
  ``DEFAULT_EPISODES_PATH``, ``DEFAULT_DATA_PATH``, ``DEFAULT_VIDEO_PATH``,
  ``CHUNK_FILE_PATTERN``, ``DEFAULT_CHUNK_SIZE``, ``DEFAULT_DATA_FILE_SIZE_IN_MB``,
  ``DEFAULT_VIDEO_FILE_SIZE_IN_MB`` and the ``DatasetInfo`` fields of ``meta/info.json``;
- ``src/lerobot/utils/constants.py``: ``DEFAULT_FEATURES`` (``timestamp``, ``frame_index``,
  ``episode_index``, ``index``, ``task_index``);
- ``src/lerobot/datasets/feature_utils.py``: ``create_empty_dataset_info`` and
  ``get_hf_features_from_features`` (shape ``(1,)`` is a scalar column, ``(n,)`` a list of
  length n, 2-D an array; ``image`` is the Hugging Face ``Image`` struct ``{bytes, path}``);
- ``src/lerobot/utils/feature_utils.py``: camera features are ``(height, width, channels)``;
- ``src/lerobot/datasets/dataset_writer.py``: ``timestamp = frame_index / fps``, ``index``
  global, whole episodes per data file, a new file past the size limit.

The code here is ours; only the layout is LeRobot's. Images are stored as ``dtype: "image"``
features (PNG bytes inside the parquet files); ``video`` features are not written, and the
importer refuses to map them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from fabrivla_rl.errors import DataError

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
CHUNK_FILE_PATTERN = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE_PATTERN + ".parquet"
DATA_PATH = "data/" + CHUNK_FILE_PATTERN + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE_PATTERN + ".mp4"
CHUNKS_SIZE = 1000  # files per chunk directory
DATA_FILES_SIZE_IN_MB = 100  # a data file is closed once it holds about this much
VIDEO_FILES_SIZE_IN_MB = 200
#: What this project adds beside LeRobot's files (LeRobot reads none of it): the source kind,
#: its suite, task table and settings, so a dataset exported here imports back exactly.
FABRIVLA_META = "meta/fabrivla.json"

#: The features every LeRobot frame has (LeRobot fills them while recording).
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
IMAGE_NAMES = ["height", "width", "channels"]

#: Control rates (Hz) of the registered suites, for the exported ``fps`` when the caller gives
#: no rate (the command passes the suite embodiment's). MT50 and LIBERO: LeRobot's own env
#: configs (``src/lerobot/envs/configs.py``: MetaworldEnv fps 80, LiberoEnv fps 20 =
#: robosuite's control_freq); D1-T and ManiSkill: this project's suites (10 Hz and 20 Hz).
CONTROL_RATES = {"mt50": 80, "libero": 20, "libero-safety": 20, "d1t": 10, "maniskill": 20}
#: The rate of any other suite unless one is given.
DEFAULT_FPS = 10


def control_rate(suite: str) -> int | None:
    """The control rate of a registered suite, ``None`` for any other."""
    return CONTROL_RATES.get(suite)


def spec(dtype: str, shape, names=None, info: dict | None = None) -> dict:
    """One entry of ``info.json``'s ``features``.

    Examples:
        >>> spec("float32", (4,))
        {'dtype': 'float32', 'shape': [4], 'names': None}
    """
    out = {"dtype": dtype, "shape": [int(n) for n in shape], "names": names}
    if info:
        out["info"] = info
    return out


def image_spec(height: int, width: int, info: dict | None = None) -> dict:
    """An RGB ``image`` feature, ``(height, width, channels)`` as LeRobot's cameras are."""
    return spec("image", (height, width, 3), IMAGE_NAMES, {"is_depth_map": False, **(info or {})})


def image_hw(key: str, feature: dict) -> tuple[int, int, int]:
    """``(height, width, channels)`` of an image feature, channel-first specs included."""
    shape, names = list(feature.get("shape") or []), feature.get("names") or []
    if len(shape) != 3:
        raise DataError(f"image feature {key} has shape {shape}; LeRobot images are (height, width, channels)")
    channel_first = (list(names)[:1] in (["channel"], ["channels"])) or (shape[0] in (1, 3) and shape[2] not in (1, 3))
    if channel_first:
        return shape[1], shape[2], shape[0]
    return shape[0], shape[1], shape[2]


def data_path(chunk_index: int, file_index: int, template: str = DATA_PATH) -> str:
    return template.format(chunk_index=chunk_index, file_index=file_index)


def next_file(chunk_index: int, file_index: int, chunks_size: int = CHUNKS_SIZE) -> tuple[int, int]:
    """The (chunk, file) after this one: a chunk directory holds ``chunks_size`` files."""
    return (chunk_index + 1, 0) if file_index == chunks_size - 1 else (chunk_index, file_index + 1)


def read_info(root: Path) -> dict:
    """``meta/info.json`` of a LeRobot v3 dataset; a missing file or another version is a :class:`DataError`.

    Examples:
        >>> info = read_info(Path("runs/lerobot_demos"))
        >>> info["codebase_version"], sorted(info["features"])[:2]
        ('v3.0', ['action', 'episode_index'])
    """
    path = Path(root) / INFO_PATH
    if not path.is_file():
        raise DataError(f"{root} is not a LeRobot dataset (no {INFO_PATH})")
    try:
        info = json.loads(path.read_text())
    except ValueError as err:
        raise DataError(f"corrupt {path}: {err}") from err
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        hint = (
            "; convert it with LeRobot: python -m lerobot.scripts.convert_dataset_v21_to_v30"
            if version.startswith("v2")
            else ""
        )
        raise DataError(f"{root} is a LeRobot {version or 'unversioned'} dataset; this reads codebase v3.x{hint}")
    if not isinstance(info.get("features"), dict) or not info.get("fps"):
        raise DataError(f"{path} lacks 'features' or 'fps'")
    return info


def write_json(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=4) + "\n")


# -- Arrow columns ---------------------------------------------------------------
def _arrow():
    import pyarrow as pa

    return pa


def arrow_type(dtype: str):
    pa = _arrow()
    return pa.from_numpy_dtype(np.dtype(dtype))


def to_arrow(values: np.ndarray, feature: dict):
    """The column of ``values`` (``(N, *shape)``) as LeRobot stores it: a scalar column for
    shape ``(1,)``, fixed-size lists (nested for 2-D) otherwise."""
    pa = _arrow()
    shape = tuple(feature["shape"])
    values = np.ascontiguousarray(values, dtype=np.dtype(feature["dtype"]))
    n = values.shape[0]
    if values.size != n * math.prod(shape):
        raise DataError(f"values of shape {values.shape} do not fit the feature shape {list(shape)}")
    if shape == (1,):
        return pa.array(values.reshape(n), type=arrow_type(feature["dtype"]))
    column = pa.array(values.reshape(-1), type=arrow_type(feature["dtype"]))
    for width in reversed(shape):
        column = pa.FixedSizeListArray.from_arrays(column, width)
    return column


def from_arrow(column, feature: dict, key: str) -> np.ndarray:
    """``(N, *shape)`` numpy values of a parquet column written by LeRobot (or by :func:`to_arrow`).

    Lists of any kind (fixed-size, variable, Hugging Face ``Array2D`` storage) are flattened; a
    column whose values per frame do not match the declared shape is a :class:`DataError`.
    """
    pa = _arrow()
    shape = tuple(int(s) for s in feature["shape"])
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    n = len(array)
    while True:
        if isinstance(array, pa.ExtensionArray):
            array = array.storage
        elif (
            pa.types.is_list(array.type)
            or pa.types.is_large_list(array.type)
            or pa.types.is_fixed_size_list(array.type)
        ):
            array = array.flatten()
        else:
            break
    if array.null_count:
        raise DataError(f"feature {key} has missing values")
    values = array.to_numpy(zero_copy_only=False)
    per_frame = values.size / n if n else math.prod(shape)
    if values.size != n * math.prod(shape):
        raise DataError(
            f"feature {key}: {INFO_PATH} declares shape {list(shape)} but the data holds {per_frame:g} values per frame"
        )
    return values.reshape(n, *shape).astype(np.dtype(feature["dtype"]), copy=False)


def hf_features(features: dict) -> dict:
    """The Hugging Face ``datasets`` feature table of ``features`` (parquet schema metadata), so
    ``datasets`` alone decodes the images; LeRobot passes its own table and needs none."""

    def value(dtype):
        return {"dtype": dtype, "_type": "Value"}

    out = {}
    for key, ft in features.items():
        shape = tuple(ft["shape"])
        if ft["dtype"] == "image":
            out[key] = {"_type": "Image"}
        elif shape == (1,):
            out[key] = value(ft["dtype"])
        else:  # fixed-size lists, nested for 2-D (LeRobot itself reads 2-D as Array2D, a cast it does)
            nested = value(ft["dtype"])
            for width in reversed(shape):
                nested = {"feature": nested, "length": width, "_type": "List"}
            out[key] = nested
    return out
