"""``fabrivla-rl reproduce``: regenerate what is missing or stale, in dependency order, and check the rest.

A step runs its entry's command (a ``fabrivla-rl`` subprocess; a killed step resumes with the
same command, or its ``resume`` flag, on the next ``reproduce``), then compares what it made
with what the manifest recorded: the content digest where the step is deterministic, the
previous output within the entry's tolerance where it is not. The first mismatch stops the run
with one line naming the entry and what differs. ``--update`` records the new digests and times
instead (new results on purpose: new policies, a changed recipe).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

from fabrivla_rl.errors import DataError
from fabrivla_rl.reproduce.compare import differences
from fabrivla_rl.reproduce.manifest import Entry, Manifest, content_digest, environment, machine, not_ignored

MISSING, CHANGED, INPUTS_CHANGED, CURRENT = "missing", "changed", "inputs changed", "current"
INTERRUPTED, BY_HAND, UNRECORDED = "interrupted", "made by hand", "not recorded yet"


def _marker(out: Path) -> Path:
    """Present while ``reproduce`` runs a step: a later ``reproduce`` resumes that output instead of redoing it."""
    return out.with_name(f".{out.name}.reproducing")


def status(manifest: Manifest, entry: Entry) -> str:
    """Whether an entry's output is there and still what the manifest recorded, from the inputs it recorded."""
    if _marker(manifest.path(entry.name)).exists():
        return INTERRUPTED
    digest = manifest.digest(entry.name)
    if not entry.command:  # no command makes it (its note says how it was made): checked, never run
        return BY_HAND if digest is None or entry.digest in (None, digest) else CHANGED
    if digest is None:
        return MISSING
    if entry.digest is None:  # there (a study's folder holds its plan) but never produced and recorded
        return UNRECORDED
    if digest != entry.digest:
        return CHANGED
    for name, recorded in entry.inputs.items():
        if recorded is not None and manifest.entries[name].digest != recorded:
            return INPUTS_CHANGED
    return CURRENT


def steps(
    manifest: Manifest, names: list[str] | None = None, force: bool = False, state_of=None
) -> list[tuple[Entry, str]]:
    """What ``names`` (default: every committed result) need run, inputs first, with their status: an entry that is not current
    (or forced), and the inputs of such an entry that are not current themselves. A current entry's
    inputs are not needed: a fresh clone has the committed policy, not the ``runs/`` it was trained in."""
    needed: dict[str, str] = {}
    state_of = state_of or (lambda entry: status(manifest, entry))

    def visit(name: str, forced: bool) -> None:
        entry, state = manifest.entries[name], state_of(manifest.entries[name])
        if name in needed or not entry.command or (state in (CURRENT, BY_HAND) and not forced):
            return
        for dependency in entry.inputs:
            visit(dependency, False)
        needed[name] = state

    for name in names or manifest.committed():
        visit(name, force)
    return [(e, needed[e.name]) for e in manifest.order(names) if e.name in needed]


def _minutes(seconds: float | None) -> str:
    if seconds is None:
        return "time unknown"
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"


def dry_run(manifest: Manifest, names: list[str] | None = None, say=print) -> list[tuple[Entry, str]]:
    """Print the plan: every entry ``names`` reads with its status, whether it runs, its expected time."""
    known: dict[str, str] = {}  # each output digested once: a digest reads every file of a result

    def state_of(entry: Entry) -> str:
        if entry.name not in known:
            known[entry.name] = status(manifest, entry)
        return known[entry.name]

    todo = dict((e.name, state) for e, state in steps(manifest, names, state_of=state_of))
    plan = manifest.order(names)
    for i, entry in enumerate(plan, 1):
        state = todo.get(entry.name) or state_of(entry)
        command = f"fabrivla-rl {' '.join(entry.argv(manifest))}" if entry.command else "no command (see its note)"
        seconds, timed_as = manifest.expected(entry.name)
        timed = manifest.entries[timed_as] if timed_as else entry
        where = f" on {timed.machine}" if timed.machine else ""
        where += f" (as {timed_as}, the same command)" if timed_as else ""
        verb = "run" if entry.name in todo else "keep"
        say(
            f"[{i}/{len(plan)}] {verb} {entry.name} ({entry.kind}, {state}): {command} "
            f"-- expected {_minutes(seconds)}{where}"
        )
    times = [manifest.expected(name)[0] for name in todo]
    total, unknown = sum(t or 0.0 for t in times), sum(t is None for t in times)
    say(
        f"{len(todo)} of {len(plan)} steps to run, about {_minutes(total)}"
        + (f" (and {unknown} of unknown time)" if unknown else "")
    )
    return [(e, todo.get(e.name) or state_of(e)) for e in plan]


def check(manifest: Manifest, recollect: bool | set[str] = True, say=None) -> list[str]:
    """What no longer holds (empty: everything): each committed output's digest, and each recorded input
    digest against that input's entry (the fingerprint chain). Outputs under ``runs/`` are a user's own
    (``fabrivla-rl demo`` writes ``runs/demo``) and are never compared here: :func:`check_run` compares
    one when asked, so what a user ran does not change the verdict on what is committed.

    A study's report is also re-rendered from its compact tables and (``recollect``: every study,
    or the names in it) two of its episodes are collected again and compared with them; ``say``
    hears what was skipped and why."""
    problems, committed = [], set(manifest.committed())
    for entry in manifest.order():
        digest = manifest.digest(entry.name) if entry.name in committed else None
        if digest is not None and entry.digest is not None and digest != entry.digest:
            problems.append(
                f"{entry.name}: {entry.out} is not what the manifest recorded (digest {entry.digest} -> {digest}); "
                f"regenerate it with `fabrivla-rl reproduce {entry.name}`"
            )
        if digest is not None and (digest == entry.digest or entry.digest is None):
            from fabrivla_rl.reproduce.rerender import rerender_problems

            problems += rerender_problems(entry, manifest.path(entry.name))
            if recollect is True or (recollect and entry.name in recollect):
                from fabrivla_rl.reproduce.recollect import recollect_problems

                problems += recollect_problems(entry, manifest.path(entry.name), say=say)
        for name, recorded in entry.inputs.items():
            current = manifest.entries[name].digest
            if recorded is not None and current != recorded:
                problems.append(
                    f"{entry.name}: made from {name} at digest {recorded}, which the manifest now records "
                    f"as {current}; regenerate it with `fabrivla-rl reproduce {entry.name} --update`"
                )
    return problems


def check_run(manifest: Manifest, name: str, run: str | Path, say=print) -> None:
    """Compare a user's own output of entry ``name`` (their ``runs/demo``, say) with the recorded one:
    exactly by the recorded digest or, within the entry's tolerance, with what the repository commits
    of it: a committed entry's own output, or the published copy of a ``runs/`` one (the demo's
    report, ``artifacts/demo``). Raises DataError in one line naming what differs.

    Examples:
        >>> check_run(Manifest.load("artifacts/manifest.json"), "demo", "runs/demo")  # doctest: +SKIP
        demo: runs/demo matches the committed artifacts/demo within 1e-05 (digest 9220950d9454b8b2, recorded 1cc41fa9325bc394)
    """
    entry = manifest.order([name])[-1]
    run = Path(run)
    if not run.exists():
        raise DataError(f"{name}: {run} does not exist; run `fabrivla-rl {' '.join(entry.argv(manifest))}` first")
    if entry.digest is None:
        raise DataError(
            f"{name}: the manifest records no digest of its output, so there is nothing to compare {run} with"
        )
    bases = tuple(dict.fromkeys(filter(None, (str(manifest.root), entry.made_in))))
    digest = content_digest(run, bases, not_ignored(manifest.root, run))
    if digest == entry.digest:
        say(f"{name}: {run} is what the manifest recorded (digest {digest})")
        return
    committed = set(manifest.committed())
    copy = entry if name in committed else _committed_copy(manifest, name, committed)
    if copy is None or entry.tolerance is None:
        raise DataError(
            f"{name}: {run} is not what the manifest recorded (digest {entry.digest} -> {digest}); "
            + (
                "its step is exact (no tolerance)"
                if copy
                else "the repository commits no copy of it to compare within a tolerance"
            )
        )
    if copy is entry:
        moved = differences(manifest.path(name), run, entry.tolerance, names=(f"the committed {entry.out}", "this run"))
    else:
        moved = _published_differences(run, manifest.path(copy.name), entry.tolerance)
    where = f"the committed {copy.out}"
    if moved:
        shown = "; ".join(moved[:3]) + (f" (and {len(moved) - 3} more)" if len(moved) > 3 else "")
        raise DataError(f"{name}: {run} differs from {where} beyond {entry.tolerance:g}: {shown}")
    say(f"{name}: {run} matches {where} within {entry.tolerance:g} (digest {digest}, recorded {entry.digest})")


def _committed_copy(manifest: Manifest, name: str, committed: set[str]) -> Entry | None:
    """The committed entry that publishes entry ``name``'s report (``demo --out {name} --publish {out}``)."""
    for entry in manifest.entries.values():
        command = entry.command
        if entry.name in committed and command[:1] == ["demo"] and "--publish" in command and f"{{{name}}}" in command:
            return entry
    return None


def _published_differences(run: Path, published: Path, tolerance: float) -> list[str]:
    """What differs between ``run``'s report published the way the committed copy was, and that copy."""
    import tempfile

    from fabrivla_rl.studies.demo.publish import SCREENSHOT, publish_report

    with tempfile.TemporaryDirectory() as tmp:
        mine = Path(tmp) / "published"
        publish_report(run / "report", mine, say=lambda _: None, shoot=False)
        _same_provenance(mine / "report.json", published / "report.json")
        names = (f"the committed {published.name}", "this run")
        return differences(published, mine, tolerance, names=names, leave_out=(SCREENSHOT,))


#: Fields of a demo report that say where and on what it ran, not what it found.
PROVENANCE = (("machine",), ("request", "out"))


def _same_provenance(mine: Path, committed: Path) -> None:
    """Give ``mine`` the committed report's :data:`PROVENANCE` fields: your run names your machine
    and your ``--out``, which are not results."""
    import json

    if not (mine.exists() and committed.exists()):
        return
    ours, theirs = json.loads(mine.read_text()), json.loads(committed.read_text())
    for path in PROVENANCE:
        a, b = ours, theirs
        for key in path[:-1]:
            a, b = a.get(key, {}), b.get(key, {})
        if path[-1] in b and isinstance(a, dict):
            a[path[-1]] = b[path[-1]]
    mine.write_text(json.dumps(ours, indent=2))


def reproduce(
    manifest: Manifest,
    names: list[str] | None = None,
    *,
    update: bool = False,
    force: bool = False,
    say=print,
    runner=None,
) -> list[dict]:
    """Run the steps ``names`` need; returns one record per step run. Stops (DataError) on a mismatch.

    Examples:
        >>> reproduce(Manifest.load("artifacts/manifest.json"), ["demo"])  # doctest: +SKIP
        [1/1] demo: fabrivla-rl demo --out artifacts/demo (expected 6 min) ... 5.8 min, digest 3f2a… as recorded
    """
    runner = runner or (lambda argv: _run_command(argv, manifest.root))
    plan = steps(manifest, names, force=force)
    done = []
    for i, (entry, state) in enumerate(plan, 1):
        argv = entry.argv(manifest)
        say(
            f"[{i}/{len(plan)}] {entry.name} ({state}): fabrivla-rl {' '.join(argv)} (expected {_minutes(entry.seconds)})"
        )
        out = manifest.path(entry.name)
        aside = out.with_name(f".{out.name}.previous")
        if state == INTERRUPTED:  # resume the output a killed step left; what it replaces is still aside
            previous = aside if aside.exists() else None
        else:  # a copy to compare with: the command runs in place (a study reads the plan and lock it holds)
            previous = _copy_aside(out, aside) if state in (CHANGED, INPUTS_CHANGED) or force else None
        out.parent.mkdir(parents=True, exist_ok=True)
        _marker(out).touch()
        t0 = time.perf_counter()
        runner(argv + ([entry.resume] if entry.resume and out.exists() else []))
        seconds = time.perf_counter() - t0
        digest = manifest.digest(entry.name)
        record = {"name": entry.name, "seconds": seconds, "digest": digest, "recorded": entry.digest}
        if update or entry.digest is None:
            if previous is not None:  # regenerated on purpose: say what moved
                moved = _first_differences(previous, out, entry.tolerance)
                say(f"    {entry.name}: {'; '.join(moved) if moved else 'the same as the previous output'}")
            # a forced re-run of a current output may redo little (a study resumes its done episodes) or all
            # of it (its run buffers are gone): the longer of the two times is what a regeneration takes
            kept = max(entry.seconds, seconds) if state == CURRENT and entry.seconds is not None else seconds
            _record(manifest, entry, digest, kept)
            manifest.save(only=[entry.name])  # a later step that fails keeps what this one recorded
        elif entry.tolerance is not None and previous is not None:
            _compare_within(entry, previous, out)
        elif digest != entry.digest:
            diff = _first_differences(previous, out, entry.tolerance) if previous is not None else []
            raise DataError(
                f"{entry.name}: the regenerated {entry.out} differs from the recorded one "
                f"(digest {entry.digest} -> {digest}{'; ' + ', '.join(diff) if diff else ''})"
                f"{'; the previous output is in ' + str(previous) if previous is not None else ''}"
            )
        _marker(out).unlink()
        if previous is not None:
            shutil.rmtree(previous, ignore_errors=True) if previous.is_dir() else previous.unlink()
        say(f"    {entry.name}: {_minutes(seconds)}, digest {digest} {'recorded' if update else 'as recorded'}")
        done.append(record)
    return done


def adopt(manifest: Manifest, names: list[str] | None = None, say=print) -> int:
    """Record the digests of the outputs that are there now (and of their inputs), running nothing:
    the first manifest of results made before it existed. Returns how many entries were recorded."""
    recorded = 0
    for entry in manifest.order(names):
        digest = manifest.digest(entry.name)
        if digest is None:
            say(f"{entry.name}: {entry.out} is not there; left unrecorded")
            continue
        entry.digest, entry.made_in = digest, entry.made_in or str(manifest.root)
        # a committed input is the one it was made from; what lies under runs/ now may be a later
        # regeneration, so an input left open there stays open (only a step run from it pins it)
        entry.inputs = {
            name: recorded if manifest.entries[name].out.startswith("runs/") else manifest.entries[name].digest
            for name, recorded in entry.inputs.items()
        }
        recorded += 1
    manifest.save()
    return recorded


def _record(manifest: Manifest, entry: Entry, digest: str | None, seconds: float) -> None:
    entry.digest, entry.seconds, entry.machine = digest, round(seconds, 1), machine()
    entry.environment = environment()
    entry.made_in = str(manifest.root)
    entry.inputs = {name: manifest.entries[name].digest for name in entry.inputs}


def _compare_within(entry: Entry, previous: Path, out: Path) -> None:
    diff = _first_differences(previous, out, entry.tolerance)
    if diff:
        raise DataError(
            f"{entry.name}: the regenerated {entry.out} differs from the previous one beyond {entry.tolerance:g} "
            f"({', '.join(diff)}); the previous output is in {previous}"
        )


def _first_differences(previous: Path, out: Path, tolerance: float | None, k: int = 3) -> list[str]:
    from fabrivla_rl.reproduce.compare import differences

    found = differences(previous, out, tolerance, names=("the previous output", "the new output"))
    return found[:k] + ([f"{len(found) - k} more"] if len(found) > k else [])


def _copy_aside(out: Path, aside: Path) -> Path | None:
    if not out.exists():
        return None
    shutil.rmtree(aside, ignore_errors=True)
    if out.is_dir():
        shutil.copytree(out, aside)
    else:
        shutil.copy2(out, aside)
    return aside


def _run_command(argv: list[str], cwd: Path) -> None:
    """Run one step in the repository root; its output (progress bars included) streams through, and
    a failure ends in one line: the step's last error line."""
    import os
    import threading

    process = subprocess.Popen([sys.executable, "-m", "fabrivla_rl.cli", *argv], cwd=cwd, stderr=subprocess.PIPE)
    tail = bytearray()

    def relay() -> None:
        while chunk := os.read(process.stderr.fileno(), 4096):
            sys.stderr.buffer.write(chunk)
            sys.stderr.flush()
            tail.extend(chunk)
            del tail[:-4096]

    reader = threading.Thread(target=relay, daemon=True)
    reader.start()
    returncode = process.wait()
    reader.join()
    if returncode:
        lines = [ln for ln in tail.decode(errors="replace").replace("\r", "\n").splitlines() if ln.strip()]
        raise DataError(f"fabrivla-rl {argv[0]} exited {returncode}: {(lines or ['(no message)'])[-1].strip()}")
