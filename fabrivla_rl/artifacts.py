"""Where the library finds committed artifacts (policies, calibrations), from any working directory.

An artifact is named ``artifact:NAME`` wherever a path is accepted (``--policy``, a study plan,
``DemoRequest.policy``), NAME being a relative path such as ``reference_policy_v3/checkpoint``.
It is looked up, first match wins, in

1. ``$FABRIVLA_ARTIFACTS`` (a directory of your own: downloaded or moved artifacts);
2. the package's bundled data, ``fabrivla_rl/bundled/`` (shipped in the wheel: what the
   library's defaults name, such as the demo's reference policy);
3. the checkout's ``artifacts/`` folder, beside the package (a clone of the repository:
   the committed checkpoints, calibrations and study outputs; ``docs/`` is documentation only).

A plain path is a path, relative to the working directory, as before.

Examples:
    >>> str(resolve("artifact:reference_policy_v3/checkpoint")).endswith("bundled/reference_policy_v3/checkpoint")
    True
    >>> resolve("runs/demo/policy/checkpoint")
    PosixPath('runs/demo/policy/checkpoint')
"""

from __future__ import annotations

import os
from pathlib import Path

from fabrivla_rl.errors import DataError

PREFIX = "artifact:"
PACKAGE = Path(__file__).resolve().parent
#: The artifact the library's defaults name: the MT10 reference policy (docs/policies_v2.md §9).
REFERENCE_POLICY = f"{PREFIX}reference_policy_v3/checkpoint"


def search_path() -> list[Path]:
    """The directories an ``artifact:`` name is looked up in, in order (see the module docstring)."""
    places = [Path(os.environ["FABRIVLA_ARTIFACTS"])] if os.environ.get("FABRIVLA_ARTIFACTS") else []
    places.append(PACKAGE / "bundled")
    checkout = PACKAGE.parent
    if (checkout / "pyproject.toml").is_file():  # a clone, not an installed wheel
        places.append(checkout / "artifacts")
    return places


def is_artifact(spec: str) -> bool:
    return isinstance(spec, str) and spec.startswith(PREFIX)


def resolve(spec: str | os.PathLike) -> Path:
    """The path ``spec`` names: an ``artifact:NAME`` looked up on :func:`search_path`, else the path itself."""
    if not is_artifact(spec):
        return Path(spec)
    name = spec[len(PREFIX) :].strip("/")
    if not name or ".." in Path(name).parts:
        raise DataError(f"'{spec}': an artifact name is a relative path such as reference_policy_v3/checkpoint")
    places = search_path()
    for place in places:
        if (place / name).exists():
            return place / name
    raise DataError(
        f"artifact '{name}' not found in {', '.join(str(p) for p in places)} "
        "(set FABRIVLA_ARTIFACTS to the directory that holds it)"
    )
