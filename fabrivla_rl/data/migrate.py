"""Converting storage schema 1 (MT50 only, before suites) to schema 2, in place.

Schema 1 stored ``task_index`` as a position in MT50's task table and no suite name.
Schema 2 names the suite and carries the task table, so conversion is a rewrite of the
JSON records: ``run.json`` / ``manifest.json`` gain ``suite`` and ``tasks``, plan items
and episode rows gain ``suite``; the tensors are unchanged (the task table written is the
one schema 1 indexed). Each converted episode is loaded once and given a commit digest.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from fabrivla_rl.data.atomic import write_digest, write_json_atomic
from fabrivla_rl.errors import DataError


def _load(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise DataError(f"cannot read {path}: {err}") from err


def _check_loads(path: Path) -> None:
    from tensordict import TensorDict

    try:
        TensorDict.load_memmap(path)
    except Exception as err:
        raise DataError(f"{path} is corrupt ({err}); remove its episode directory and migrate again") from err


def migrate(root: str | Path, suite: str, tasks: Sequence[str]) -> str:
    """Convert the schema-1 run directory or demo dataset at ``root``; return what it was."""
    root = Path(root)
    if (root / "run.json").exists():
        meta = _load(root / "run.json")
        if meta.get("schema_version") != 1:
            raise DataError(f"{root} is not a schema-1 run (schema {meta.get('schema_version')})")
        plan = _load(root / "plan.json")
        plan["version"] = 2
        plan["items"] = [
            {"item": it["item"], "suite": suite, **{k: v for k, v in it.items() if k != "item"}} for it in plan["items"]
        ]
        for episode in sorted((root / "episodes").glob("[0-9]*")):
            _check_loads(episode / "decisions")
            row = _load(episode / "episode.json")
            (episode / "episode.json").write_text(json.dumps(row | {"suite": suite}, indent=2, sort_keys=True))
            write_digest(episode)
        write_json_atomic(root / "plan.json", plan)
        write_json_atomic(root / "run.json", meta | {"schema_version": 2, "suite": suite, "tasks": list(tasks)})
        return "run"
    if (root / "manifest.json").exists():
        meta = _load(root / "manifest.json")
        if meta.get("schema_version") != 1:
            raise DataError(f"{root} is not a schema-1 dataset (schema {meta.get('schema_version')})")
        for episode in sorted(p for p in root.glob("episodes/*/[0-9]*") if p.is_dir()):
            _check_loads(episode / "steps")
            _check_loads(episode / "frames")
            write_digest(episode)
        write_json_atomic(root / "manifest.json", meta | {"schema_version": 2, "suite": suite, "tasks": list(tasks)})
        return "demo dataset"
    raise DataError(f"{root} is neither a run directory nor a demonstration dataset")
