"""MkDocs hook: the committed study reports in ``artifacts/`` become the site's ``results/`` pages.

The artifacts stay where the library finds them (``artifacts/``, outside ``docs/``); the site
shows their Markdown reports, figures and videos under ``results/<study>/`` without copying them.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
SHOWN = {".md", ".png", ".mp4"}  # a report links its figures and videos


def on_files(files, config):
    for path in sorted(ARTIFACTS.rglob("*")):
        if path.suffix in SHOWN and path.is_file():
            uri = "results/" + path.relative_to(ARTIFACTS).as_posix()
            files.append(File.generated(config, uri, abs_src_path=str(path)))
    return files
