"""On-disk helpers shared by the datasets and run buffers.

Crash-safe writes (a reader sees either nothing or the complete file or directory),
JSON records read back into dataclasses, and the settings check of a resumed run.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Callable
from pathlib import Path

from fabrivla_rl.errors import DataError


def write_json_atomic(path: Path, payload: dict) -> None:
    """Write JSON so that readers see either the old file or the complete new one."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    tmp.write_text(json.dumps(payload, indent=2, sort_keys=True))
    os.replace(tmp, path)


def commit_directory(final: Path, write: Callable[[Path], None]) -> None:
    """Fill a temporary sibling of ``final`` with ``write(tmp)``, then rename it into place.

    The rename is atomic on POSIX, so a process killed at any point leaves either no
    ``final`` or a complete one; leftovers are ``.tmp-*`` siblings that
    :func:`remove_partial_writes` deletes.
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".tmp-{final.name}-{uuid.uuid4().hex}"
    try:
        write(tmp)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def remove_partial_writes(root: Path, pattern: str) -> None:
    for tmp in root.glob(pattern):
        shutil.rmtree(tmp, ignore_errors=True)


def read_record(cls, path: Path, what: str):
    """``cls(**json)`` from ``path``; a missing or malformed file is a :class:`DataError`."""
    try:
        return cls(**json.loads(path.read_text()))
    except (OSError, ValueError, TypeError) as err:
        raise DataError(f"corrupt {what} {path}: {err}") from err


def read_versioned_json(path: Path, version: int, missing: str, what: str) -> dict:
    """The JSON object at ``path``, which must carry ``schema_version == version``.

    ``missing``: the error when there is no file; ``what`` names the file in the others.
    """
    if not path.exists():
        raise DataError(missing)
    try:
        raw = json.loads(path.read_text())
    except ValueError as err:
        raise DataError(f"corrupt {what} {path}: {err}") from err
    if raw.get("schema_version") != version:
        raise DataError(f"{path.parent} has schema version {raw.get('schema_version')}, "
                        f"this code reads version {version}")  # fmt: skip
    return raw


def settings_changes(old: dict, new: dict) -> str:
    """``"key: old -> new, ..."`` for every setting that differs ('' when none does)."""
    return ", ".join(f"{k}: {old.get(k)!r} -> {v!r}" for k, v in new.items() if old.get(k) != v)
