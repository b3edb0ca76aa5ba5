"""On-disk helpers shared by the datasets and run buffers.

Crash-safe and durable writes (a reader sees either nothing or the complete file or
directory; a commit is ``fsync``-ed — the files, their directories, and the directory entry
the rename made — before it counts, so a power loss cannot take back an episode the run
believes is done; ``benchmarks/bench_commit.py`` measures the cost per episode), a disk that
fills up during a commit ending in one line with the last committed state intact,
content digests written at commit and checked before a resume skips an episode, JSON
records read back into dataclasses, and the settings check of a resumed run.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Callable
from pathlib import Path

from fabrivla_rl.errors import DataError
from fabrivla_rl.faults import reach

#: ``fsync`` on commit (``FABRIVLA_FSYNC=0`` turns it off: only for measuring what it costs).
DURABLE = os.environ.get("FABRIVLA_FSYNC", "1") != "0"
#: The errors of a full disk, an exhausted quota or a file-size limit.
NO_SPACE = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)


def _fsync(path: Path, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root: Path) -> None:
    """``fsync`` every file and directory under ``root`` (and ``root``)."""
    if not DURABLE:
        return
    for dirpath, _, files in os.walk(root):
        for name in files:
            _fsync(Path(dirpath) / name)
        _fsync(Path(dirpath), directory=True)


def fsync_parent(path: Path) -> None:
    """``fsync`` the directory holding ``path``: the entry a rename made there is durable after it."""
    if DURABLE:
        _fsync(path.parent, directory=True)


def is_no_space(err: BaseException) -> bool:
    """A full disk, as the OS says it (``OSError``) or as torch's memmap files report it (``RuntimeError``)."""
    if isinstance(err, OSError):
        return err.errno in NO_SPACE
    return isinstance(err, RuntimeError) and any(f"{os.strerror(code)} ({code})" in str(err) for code in NO_SPACE)


def no_space(err: BaseException, what: Path) -> DataError:
    """The one-line error of a disk that filled up while ``what`` was committed."""
    return DataError(
        f"could not commit {what}: {getattr(err, 'strerror', None) or _reason(err)} (disk full or a file-size "
        "limit); what was committed "
        "before is intact — free space and rerun the same command to resume"
    )


def _reason(err: BaseException) -> str:
    return next((os.strerror(c) for c in NO_SPACE if os.strerror(c) in str(err)), str(err).splitlines()[0])


def write_json_atomic(path: Path, payload: dict) -> None:
    """Write JSON so that readers see either the old file or the complete new one (durably)."""
    atomic_write_bytes(path, json.dumps(payload, indent=2, sort_keys=True).encode())


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write a file so that readers see either the old file or the complete new one (durably)."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    with _removed_on_error(tmp, path, lambda: tmp.unlink(missing_ok=True)):
        tmp.write_bytes(data)
        if DURABLE:
            _fsync(tmp)
        reach("commit-temp-written")
        os.replace(tmp, path)
        reach("commit-renamed")
        fsync_parent(path)
        reach("commit-done")


@contextlib.contextmanager
def _removed_on_error(tmp: Path, final: Path, remove: Callable[[], None]):
    """A failed write removes its temporary copy; a full disk ends in the one-line :func:`no_space` error."""
    try:
        yield
    except OSError as err:
        remove()
        if is_no_space(err):
            raise no_space(err, final) from None
        raise


DIGEST_FILE = ".digest"
#: Not content: the digest itself, and the writer lock (it names its holder; fabrivla_rl.data.writer_lock).
NOT_CONTENT = (DIGEST_FILE, ".writer.lock")


def directory_digest(root: Path) -> str:
    """SHA-256 over the relative paths and bytes of every file under ``root`` (but the digest and lock files)."""
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file() and p.name not in NOT_CONTENT):
        h.update(str(path.relative_to(root)).encode() + b"\0")
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def write_digest(root: Path) -> None:
    (root / DIGEST_FILE).write_text(directory_digest(root))


def verify_directory(root: Path) -> str | None:
    """``None`` if ``root`` still holds what was committed, else what is wrong (one line)."""
    try:
        expected = (root / DIGEST_FILE).read_text().strip()
    except OSError:
        return f"{root} has no commit digest"
    if directory_digest(root) != expected:
        return f"{root} changed after it was committed (digest mismatch)"
    return None


def quarantine(root: Path) -> Path:
    """Move a corrupt committed directory aside (``.corrupt-<name>-<id>``) so that it is rerun."""
    target = root.parent / f".corrupt-{root.name}-{uuid.uuid4().hex[:8]}"
    os.replace(root, target)
    return target


def quarantine_corrupt(directories) -> dict[Path, str]:
    """Verify committed directories; move the corrupt ones aside. Returns ``path -> what was wrong``."""
    corrupt = {}
    for path in directories:
        problem = verify_directory(path)
        if problem is not None:
            corrupt[path] = problem
            quarantine(path)
    return corrupt


def commit_directory(final: Path, write: Callable[[Path], None]) -> None:
    """Fill a temporary sibling of ``final`` with ``write(tmp)``, then rename it into place.

    The rename is atomic on POSIX, so a process killed at any point leaves either no
    ``final`` or a complete one; leftovers are ``.tmp-*`` siblings that
    :func:`remove_partial_writes` deletes. A digest of the contents is written last
    (:func:`verify_directory` checks it before a resume counts the directory as done).
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".tmp-{final.name}-{uuid.uuid4().hex}"
    try:
        write(tmp)
        write_digest(tmp)
        fsync_tree(tmp)  # the contents are on disk before the rename makes them visible
        reach("commit-temp-written")
        os.replace(tmp, final)
        reach("commit-renamed")
        fsync_parent(final)  # and the rename itself
        reach("commit-done")
    except BaseException as err:
        shutil.rmtree(tmp, ignore_errors=True)
        if is_no_space(err):
            raise no_space(err, final) from None
        raise


def replace_checkpoint(ckpt: Path, write: Callable[[Path], None]) -> None:
    """Write a complete checkpoint beside the old one with ``write(tmp)``, fsync it, then swap it in.

    A kill at any point leaves the old checkpoint or the new one: in the one moment where the
    old one is moved aside and the new one not yet in place, :func:`recover_checkpoint` (run
    before a resume reads it) puts the old one back.
    """
    tmp, old = ckpt.with_name(f".{ckpt.name}.tmp"), ckpt.with_name(f".{ckpt.name}.old")
    shutil.rmtree(tmp, ignore_errors=True)
    with _removed_on_error(tmp, ckpt, lambda: shutil.rmtree(tmp, ignore_errors=True)):
        write(tmp)
        fsync_tree(tmp)
        reach("commit-temp-written")
        shutil.rmtree(old, ignore_errors=True)
        if ckpt.exists():
            os.replace(ckpt, old)
        reach("checkpoint-swapping")
        os.replace(tmp, ckpt)
        reach("commit-renamed")
        fsync_parent(ckpt)
        reach("commit-done")
    shutil.rmtree(old, ignore_errors=True)


def recover_checkpoint(ckpt: Path) -> None:
    """Undo a swap that a kill interrupted (see :func:`replace_checkpoint`); drop a half-written new one."""
    tmp, old = ckpt.with_name(f".{ckpt.name}.tmp"), ckpt.with_name(f".{ckpt.name}.old")
    if not ckpt.exists() and old.exists():
        os.replace(old, ckpt)
        fsync_parent(ckpt)
    shutil.rmtree(tmp, ignore_errors=True)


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
    Schema 1 (MT50-only, before suites) is refused with the command that converts it.
    """
    if not path.exists():
        raise DataError(missing)
    try:
        raw = json.loads(path.read_text())
    except ValueError as err:
        raise DataError(f"corrupt {what} {path}: {err}") from err
    if raw.get("schema_version") == 1 and version == 2:
        raise DataError(
            f"{path.parent} uses storage schema 1 (MT50 only, no suite names); convert it in place "
            f"with: fabrivla-rl migrate {path.parent}"
        )
    if raw.get("schema_version") != version:
        raise DataError(
            f"{path.parent} has schema version {raw.get('schema_version')}, this code reads version {version}"
        )
    return raw


#: Settings that records written before they existed lack, with the value those records meant.
LEGACY_PRESET = "legacy"
SETTING_DEFAULTS = {"render_preset": LEGACY_PRESET}


def settings_changes(old: dict, new: dict) -> str:
    """``"key: old -> new, ..."`` for every setting that differs ('' when none does).

    A setting ``old`` lacks counts as its :data:`SETTING_DEFAULTS` value.
    """
    old = SETTING_DEFAULTS | old
    return ", ".join(f"{k}: {old.get(k)!r} -> {v!r}" for k, v in new.items() if old.get(k) != v)
