"""The results manifest: every committed result, the command that makes it from its inputs, and its digest.

One JSON file (``artifacts/manifest.json`` for this repository's results). An entry names

* ``command``: the ``fabrivla-rl`` arguments that produce it; ``{out}`` is the entry's output
  and ``{NAME}`` another entry's output (so no step asks a reader to copy files by hand);
* ``out``: where the command writes (a committed folder under ``artifacts/``, or an ignored
  one under ``runs/`` for what is not committed, such as demonstrations);
* ``inputs``: the entries it reads, each with the digest it had when this one was produced;
* ``digest``: the :func:`content_digest` of what it produced; ``seconds``: how long it took
  on ``machine``; ``tolerance``: ``None`` where the step is deterministic on one machine
  (bit for bit), else the float tolerance a regeneration must meet;
* ``resume``: the flag that resumes the command after a kill (``train --resume``), if any;
* ``made_in``: the checkout the output was made in (results name their own paths; the digest
  reads that checkout's path and this one's as ``<BASE>``, so it is the same in any clone);
* ``environment``: the versions of what decides a result (Python, torch, NumPy, MuJoCo,
  Meta-World, TorchRL, …), the CPU and GPU, where ``fabrivla-rl reproduce`` made the output.

The digest ignores what records time or process identity (:mod:`fabrivla_rl.reproduce.compare`):
a regeneration on the same machine matches it exactly where the step is deterministic.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from dataclasses import asdict, dataclass, field
from pathlib import Path

from fabrivla_rl.errors import ConfigurationError, DataError

VERSION = 1


@dataclass
class Entry:
    """One result: how it is made, from what, and what it was.

    Examples:
        >>> Entry("demos", ["collect-demos", "--tasks", "reach-v3", "--out", "{out}"], "runs/demos", kind="data")
        Entry(name='demos', command=['collect-demos', '--tasks', 'reach-v3', '--out', '{out}'], out='runs/demos', ...)
    """

    name: str
    command: list[str]
    out: str
    kind: str = "result"
    inputs: dict[str, str | None] = field(default_factory=dict)  # entry name -> its digest when this one was made
    digest: str | None = None
    seconds: float | None = None
    tolerance: float | None = None
    resume: str | None = None
    machine: str | None = None
    note: str = ""  # where the command comes from, what manual step it replaces
    made_in: str | None = None  # the checkout its output was made in: the paths it names start there
    environment: dict | None = None  # versions, CPU and GPU where reproduce made it (:func:`environment`)

    def __repr__(self) -> str:
        return f"Entry(name={self.name!r}, command={self.command!r}, out={self.out!r}, ...)"

    def argv(self, manifest: Manifest) -> list[str]:
        """The command with ``{out}`` and ``{NAME}`` filled in from the manifest's outputs."""
        names = {name: str(manifest.path(name)) for name in manifest.entries} | {"out": str(manifest.path(self.name))}
        try:
            return [part.format(**names) for part in self.command]
        except (KeyError, IndexError) as err:
            raise ConfigurationError(f"manifest entry {self.name}: its command names {err}, not an entry") from err


def _spec(entry: Entry) -> dict:
    """An entry as the manifest file holds it (its name is the key; an unknown environment is left out)."""
    return {k: v for k, v in asdict(entry).items() if k != "name" and not (k == "environment" and v is None)}


@dataclass
class Manifest:
    """The entries of a manifest file, resolved against the folder the file lives in.

    Examples:
        >>> manifest = Manifest.load("artifacts/manifest.json")  # doctest: +SKIP
        >>> [e.name for e in manifest.order(["demo"])]  # doctest: +SKIP
        ['reference_policy_v3', 'demo']
    """

    root: Path
    entries: dict[str, Entry]
    path_: Path | None = None

    @classmethod
    def load(cls, path: str | Path) -> Manifest:
        path = Path(path)
        try:
            raw = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise DataError(f"cannot read the results manifest {path}: {err}") from err
        if raw.get("version") != VERSION:
            raise DataError(f"{path}: manifest version {raw.get('version')}, expected {VERSION}")
        root = (path.parent / raw.get("root", ".")).resolve()
        try:
            entries = {name: Entry(name=name, **spec) for name, spec in raw["entries"].items()}
        except (KeyError, TypeError) as err:
            raise DataError(f"{path}: a manifest entry does not parse ({err})") from err
        manifest = cls(root, entries, path)
        for entry in entries.values():
            unknown = sorted(set(entry.inputs) - set(entries))
            if unknown:
                raise DataError(f"{path}: entry {entry.name} reads {', '.join(unknown)}, which the manifest lacks")
        manifest.order()  # refuses a cycle
        return manifest

    def save(self, path: str | Path | None = None, only: list[str] | None = None) -> None:
        """Write the manifest; with ``only``, write those entries into the file as it is now.

        A long ``reproduce`` records each step with ``only`` = that step, so an entry declared or
        pruned in the file while it runs (hours, for a study) survives its writes."""
        path = Path(path or self.path_)
        entries = {name: _spec(e) for name, e in self.entries.items() if only is None or name in only}
        if only is not None and path.exists():
            entries = json.loads(path.read_text())["entries"] | entries
        root = Path(_relative(self.root, path.parent))
        path.write_text(json.dumps({"version": VERSION, "root": str(root), "entries": entries}, indent=2) + "\n")

    def committed(self) -> list[str]:
        """The entries whose output is committed (not under ``runs/``): what a plain ``reproduce`` aims at;
        the demonstrations and training runs under ``runs/`` run only where one of them needs them."""
        return [name for name, e in self.entries.items() if not e.out.startswith("runs/")]

    def path(self, name: str) -> Path:
        return self.root / self.entries[name].out

    def order(self, names: list[str] | None = None) -> list[Entry]:
        """``names`` (default: all) and everything they read, inputs first."""
        unknown = sorted(set(names or ()) - set(self.entries))
        if unknown:
            raise ConfigurationError(f"no manifest entry {', '.join(unknown)}; entries: {', '.join(self.entries)}")
        ordered, state = [], {}

        def visit(name: str, chain: tuple[str, ...]) -> None:
            if state.get(name) == "done":
                return
            if state.get(name) == "open":
                raise DataError(f"the manifest's inputs form a cycle: {' -> '.join((*chain, name))}")
            state[name] = "open"
            for dependency in self.entries[name].inputs:
                visit(dependency, (*chain, name))
            state[name] = "done"
            ordered.append(self.entries[name])

        for name in names or list(self.entries):
            visit(name, ())
        return ordered

    def expected(self, name: str) -> tuple[float | None, str | None]:
        """``(seconds, timed_as)``: an entry's recorded time or, where it has none, that of an entry
        with the same command (``timed_as`` names it; ``None``: its own time): two datasets
        collected alike take alike."""
        entry = self.entries[name]
        if entry.seconds is not None or not entry.command:
            return entry.seconds, None
        same = [e for e in self.entries.values() if e.command == entry.command and e.seconds is not None]
        return (same[0].seconds, same[0].name) if same else (None, None)

    def digest(self, name: str) -> str | None:
        """The current content digest of an entry's output (None: not there)."""
        path = self.path(name)
        if not path.exists():
            return None
        bases = tuple(dict.fromkeys(filter(None, (str(self.root), self.entries[name].made_in))))
        return content_digest(path, bases, not_ignored(self.root, path))


def content_digest(path: str | Path, bases: tuple[str, ...] = (), files: list[Path] | None = None) -> str:
    """SHA-256 over an output's files as :mod:`~fabrivla_rl.reproduce.compare` sees them (time and process
    identity left out, the checkout paths ``bases`` replaced), so two runs of a deterministic step agree.
    ``path`` may be one file; ``files`` restricts a folder to these (what git tracks of it)."""
    from fabrivla_rl.reproduce.compare import comparable_bytes, compared_files

    path = Path(path)
    root, chosen = (path.parent, {path.name: path}) if path.is_file() else (path, compared_files(path))
    if (
        files is not None
    ):  # absolute, not resolved: both lists name the same checkout (a realpath per file cost seconds)
        keep = {os.path.abspath(f) for f in files}
        chosen = {rel: f for rel, f in chosen.items() if os.path.abspath(f) in keep}
    h = hashlib.sha256()
    for rel, file in sorted(chosen.items()):
        h.update(rel.encode() + b"\0" + comparable_bytes(file, root, bases) + b"\0")
    return h.hexdigest()[:16]


def not_ignored(repo: Path, path: Path) -> list[Path] | None:
    """The files under ``path`` that git does not ignore (tracked or not), or None where git does not
    apply (no repository, or the whole output is ignored, as ``runs/`` is): then every file counts.
    A committed result digests what a clone has of it, not the buffers a local run left beside it."""
    import subprocess

    try:
        listed = subprocess.run(
            ["git", "-C", str(repo), "ls-files", "-co", "--exclude-standard", "-z", "--", str(path)],
            capture_output=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    names = [n for n in listed.decode().split("\0") if n]
    return [repo / n for n in names] or None


def machine() -> str:
    """This machine in a few words, recorded beside each step's time."""
    import os

    import torch

    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}"


#: The packages whose versions decide a result (a simulator's contact solver, a kernel's sum order).
DECIDING_PACKAGES = (
    "torch",
    "numpy",
    "mujoco",
    "metaworld",
    "gymnasium",
    "torchrl",
    "tensordict",
    "transformers",
    "robosuite",
    "scipy",
)


def environment() -> dict:
    """What a result was made with: Python and the :data:`DECIDING_PACKAGES` versions, the CPU and the GPU.

    Examples:
        >>> sorted(environment())[:3]
        ['cpu', 'gpu', 'packages']
    """
    import os
    from importlib.metadata import PackageNotFoundError, version

    packages = {}
    for name in DECIDING_PACKAGES:
        try:
            packages[name] = version(name)
        except PackageNotFoundError:
            continue
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(
            ln.split(":", 1)[1].strip()
            for ln in Path("/proc/cpuinfo").read_text().splitlines()
            if ln.startswith("model name")
        )
    except (OSError, StopIteration):
        pass
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {
        "cpu": f"{cpu} ({os.cpu_count()} CPUs)",
        "gpu": gpu,
        "packages": packages,
        "python": platform.python_version(),
    }


def _relative(path: Path, start: Path) -> str:
    import os

    return os.path.relpath(Path(path).resolve(), Path(start).resolve())
