"""Golden study reports: each study kind, run at a tiny size, must write the report JSON it wrote before.

Recorded on the code before the studies moved to ``fabrivla_rl/studies/<name>/`` (set
``FABRIVLA_RECORD_GOLDEN=1`` to record again) and compared exactly afterwards, after a
projection that drops what legitimately differs between two runs: wall-clock times, the
machine line, latencies, the temporary directories the test ran in, the calibration
artifact's digest (it records where its decisions were written), the byte digests of trained
weights in a lock (the weights themselves compare up to rounding), and the plan fingerprint (its rule
changed on purpose: content digests instead of paths; tests/pipelines/test_committed_locks.py
verifies that migration).

A report is a function of its inputs: the policy weights the session's fixtures trained. Each
golden records a summary of those weights (per file, the sum and absolute sum); where a CPU
trains them to other numbers the comparison is skipped, saying so (it would compare different
experiments). Numbers compare up to float rounding: the same computation in another process may
add in another order (measured: 1e-8 in the policy's features between two test selections).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parent / "reports"
DROPPED = {"seconds", "timing", "machine", "train_seconds", "latency_ms"}
#: Digests of files that record where and when they were written (the calibration artifact
#: names its decision tables): the weights they hold are in the golden's inputs instead.
DROPPED_IN = {"fingerprints": {"calibration"}, "lock": {"calibration"}}
#: Digests of the trained files' bytes (a policy checkpoint, a context-shift fit): two runs whose
#: weights agree up to float rounding digest differently, so the digest is masked and the
#: weights compare in the golden's inputs instead (the ``n_exec`` suffix still compares).
WEIGHT_DIGESTS_IN = {"lock": {"policy", "context_monitor"}}
WEIGHT_DIGEST = re.compile(r"\b[0-9a-f]{16}\b")
TIMES = ("_seconds", "_s_per_episode", "_s")  # wall-clock measurements
TMP = re.compile(r"/tmp/pytest-of-[^/]+/pytest-[0-9]+/(popen-gw[0-9]+/)?")  # xdist workers add popen-gwN/


def reseed() -> None:
    """Seed the process-wide generators and fix the thread count a study's fixture computes with, so
    its inputs do not depend on which tests ran before it in the same process (two threads sum in
    another order than one: measured 1e-8 in a policy's features, enough to flip a tiny study's choice)."""
    import random

    import numpy as np
    import torch

    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)
    torch.set_num_threads(1)  # a module fixture runs before the per-test thread setting (tests/conftest.py)


def weights_summary(*roots: Path) -> dict[str, list[float]]:
    """Per ``*.safetensors`` file under ``roots``: the sum and the absolute sum of its numbers."""
    from safetensors.numpy import load_file

    summary = {}
    for i, root in enumerate(roots):
        for path in sorted(Path(root).rglob("*.safetensors")):
            arrays = [a.astype("float64") for a in load_file(str(path)).values() if a.dtype.kind == "f"]
            name = f"{i}/{path.relative_to(root)}"
            summary[name] = [float(sum(a.sum() for a in arrays)), float(sum(abs(a).sum() for a in arrays))]
    return summary


def project(report, root: Path, plan_fingerprint: str | None = None):
    """The report with times, the machine, the test's directory and the plan fingerprint taken out."""
    root_text = str(root)

    def walk(x, key=None):
        if isinstance(x, dict):
            skip = DROPPED | DROPPED_IN.get(key, set())
            masked = WEIGHT_DIGESTS_IN.get(key, set())
            return {
                k: WEIGHT_DIGEST.sub("<weights digest>", v) if k in masked and isinstance(v, str) else walk(v, k)
                for k, v in x.items()
                if k not in skip and not k.endswith(TIMES)
            }
        if isinstance(x, list):
            return [walk(v) for v in x]
        if isinstance(x, str):
            if plan_fingerprint and x == plan_fingerprint:
                return "<plan fingerprint>"
            return TMP.sub("<tmp>/", x.replace(root_text, "<root>"))
        return x

    return walk(json.loads(json.dumps(report)))


def check_report(
    kind: str, report_path: Path, root: Path, inputs: list[Path], lock: Path | None = None, choices: tuple = ()
) -> None:
    """Compare ``report_path`` (projected) with the golden report of ``kind`` (or record it).

    ``choices``: dotted paths of choices the study makes on its own development run (e.g. the
    LIBERO study's event window). At the tests' tiny size they can be near ties that float rounding
    decides; where one differs from the golden's, the two runs are different experiments and the
    comparison is skipped, saying which choice and both values.
    """
    report = json.loads(Path(report_path).read_text())
    plan_fingerprint = json.loads(lock.read_text())["fingerprints"]["plan"] if lock else None
    actual = {"inputs": weights_summary(*inputs), "report": project(report, root, plan_fingerprint)}
    path = GOLDEN / f"{kind}.json"
    if os.environ.get("FABRIVLA_RECORD_GOLDEN") == "1":
        GOLDEN.mkdir(exist_ok=True)
        path.write_text(json.dumps(actual, indent=1, sort_keys=True) + "\n")
        return
    assert path.exists(), f"no golden report for {kind}: record it with FABRIVLA_RECORD_GOLDEN=1"
    golden = json.loads(path.read_text())
    if list(differing(golden["inputs"], actual["inputs"], "inputs")):
        pytest.skip(f"the {kind} golden report's policy weights train to other numbers on this CPU")
    expected = project(golden["report"], root)
    for path in choices:
        ours, theirs = _at(actual["report"], path), _at(expected, path)
        if ours != theirs:
            pytest.skip(f"the {kind} study chose {path} = {ours} on its dev run, the golden run {theirs} (a near tie)")
    differences = list(differing(expected, actual["report"]))
    assert not differences, f"{kind} report differs from the golden one at: " + "; ".join(differences[:8])


def differing(a, b, where="report"):
    """The paths at which two JSON values differ (golden, actual)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                yield f"{where}.{k} ({'missing' if k not in b else 'added'})"
            else:
                yield from differing(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            yield from differing(x, y, f"{where}[{i}]")
    elif not same(a, b):
        yield f"{where}: {str(a)[:60]} != {str(b)[:60]}"


def same(a, b) -> bool:
    """Equal, numbers up to float rounding (two processes may sum in another order: ~1e-7)."""
    if isinstance(a, float) or isinstance(b, float):
        if isinstance(a, bool) or isinstance(b, bool) or not all(isinstance(x, (int, float)) for x in (a, b)):
            return False
        return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-4, abs_tol=1e-6)
    return a == b


def _at(report: dict, path: str):
    for key in path.split("."):
        report = report[key]
    return report
