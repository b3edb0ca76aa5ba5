"""Chaos harness: SIGKILL each long command at named fault sites, resume it, compare with an uninterrupted run.

Every case runs a command on a tiny configuration with ``FABRIVLA_FAULT=<site>@<n>``
(:mod:`fabrivla_rl.faults`: the ``n``-th time the process reaches the site it is SIGKILLed,
the command's main process first when the site is in a worker), checks what the kill left
(every committed directory verifies against its digest: nothing partial can be read), resumes
it with the command's documented resume form (the same command; ``train --resume``), and
compares the result with an uninterrupted run of the same command, file by file:

* byte for byte, except
* what records time (``latency_s`` columns, ``seconds`` / ``*_s`` / ``*_per_s`` JSON fields,
  the ``samples_per_s`` log), what names the run's process (``.writer.lock``), the content
  digests that cover the timing columns, and the claim ledger;
* JSON files compare after dropping those fields, Markdown and HTML reports after dropping the
  lines that state how long this invocation took; CSV training logs compare as the value the
  log reader returns per step (a resumed run repeats the steps since its last checkpoint).

A case is **equal: yes** when the kill landed (the process died by SIGKILL), the resumed run
exited 0, and nothing but the above differs. The toy suite (``tests/toy_suite.py``: pure
Python, no simulator) keeps a case to seconds; MT50 covers a real simulator.

Usage:
    PYTHONPATH=. python benchmarks/chaos.py                    # every case: the docs' table
    PYTHONPATH=. python benchmarks/chaos.py --sample 3 --seed 7  # a seeded subset (CI)
Writes ``benchmarks/results/chaos.json`` and prints the markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOY = "tests.toy_suite:SUITE"
sys.path.insert(0, str(ROOT))  # the toy suite and the tiny demo live in the tests
from tests.tiny_demo import TINY_DEMO  # noqa: E402

TOY_TASKS = "reach-left,reach-right"
TIMEOUT_S = 300


@dataclass(frozen=True)
class Scenario:
    """One command on a tiny configuration, the sites it is killed at, and its resume form."""

    command: str
    argv: tuple[str, ...]  # after ``fabrivla-rl``; ``{out}`` and the workspace's ``{names}`` are filled in
    sites: dict[str, int]  # site -> which arrival kills
    resume_flag: str | None = None  # e.g. ``--resume`` (train); None: the same command resumes
    needs: tuple[str, ...] = ()
    label: str = ""
    start_from: str | None = None  # a workspace input copied into OUT first (jcac-study continues a design)
    declare: dict | None = None  # a study plan to write and declare first (``{out}``, ``{names}`` filled in)
    #: None: bit for bit. A number: float tensors and JSON numbers within it (a learned policy batched
    #: over 2 workers: a resumed run batches other episodes together, float32 sums in another order).
    atol: float | None = None
    quick: bool = True  # a case in well under a minute here: CI draws from these
    lockable: bool = True  # a declared plan is locked first (``study declare``); the ablation has no lock

    @property
    def name(self) -> str:
        return self.label or self.command


COMMIT_SITES = {"commit-temp-written": 3, "commit-renamed": 3, "commit-done": 3}
SCENARIOS = (
    Scenario(
        "collect-demos",
        (
            "collect-demos",
            "--suite",
            TOY,
            "--tasks",
            TOY_TASKS,
            "--episodes",
            "3",
            "--image-size",
            "28",
            "--workers",
            "2",
            "--out",
            "{out}",
        ),
        COMMIT_SITES | {"worker-episode": 40},
    ),
    Scenario(
        "train",
        (
            "train",
            "--data",
            "{demos}",
            "--config",
            "tiny",
            "--steps",
            "12",
            "--batch-size",
            "4",
            "--checkpoint-every",
            "4",
            "--out",
            "{out}",
        ),
        {"checkpoint-half-written": 2, "checkpoint-swapping": 2, "commit-temp-written": 2, "commit-renamed": 2},
        resume_flag="--resume",
        needs=("demos",),
        label="train (FabriVLA)",
    ),
    Scenario(
        "train",
        (
            "train",
            "--policy-class",
            "tinyvla",
            "--data",
            "{demos}",
            "--steps",
            "12",
            "--batch-size",
            "4",
            "--checkpoint-every",
            "4",
            "--out",
            "{out}",
        ),
        {"checkpoint-half-written": 2, "checkpoint-swapping": 2},
        resume_flag="--resume",
        needs=("demos",),
        label="train (TinyVLA)",
    ),
    Scenario(
        "collect",
        (
            "collect",
            "--suite",
            TOY,
            "--tasks",
            TOY_TASKS,
            "--episodes",
            "3",
            "--image-size",
            "28",
            "--workers",
            "2",
            "--out",
            "{out}",
        ),
        COMMIT_SITES | {"worker-episode": 8},
        label="collect (toy: 2 workers)",
    ),
    Scenario(
        "collect",
        (
            "collect",
            "--policy",
            "{policy}",
            "--suite",
            TOY,
            "--tasks",
            TOY_TASKS,
            "--episodes",
            "2",
            "--image-size",
            "28",
            "--workers",
            "1",
            "--out",
            "{out}",
        ),
        {"commit-renamed": 2, "worker-episode": 15},
        needs=("policy",),
        label="collect (FabriVLA policy)",
    ),
    Scenario(
        "collect",
        (
            "collect",
            "--policy",
            "{server}",
            "--suite",
            TOY,
            "--tasks",
            TOY_TASKS,
            "--episodes",
            "2",
            "--image-size",
            "28",
            "--workers",
            "2",
            "--out",
            "{out}",
        ),
        {"commit-done": 2, "worker-episode": 15},
        needs=("server",),
        label="collect (serve client: ws://)",
        quick=False,
        atol=1e-5,  # two workers' queries go to the server in one batch: other rows beside it after a resume
    ),
    Scenario(
        "collect",
        (
            "collect",
            "--tasks",
            "reach-v3,button-press-v3",
            "--episodes",
            "2",
            "--image-size",
            "32",
            "--max-steps",
            "60",
            "--workers",
            "2",
            "--out",
            "{out}",
        ),
        {"commit-done": 2, "worker-episode": 10},
        label="collect (MT50)",
    ),
    Scenario(
        "jcac-design",
        (
            "jcac-design",
            "--policy",
            "{policy}",
            "--tasks",
            TOY_TASKS,
            "--scale-fit",
            "6",
            "--dev",
            "4",
            "--alpha",
            "0.2",
            "--image-size",
            "28",
            "--workers",
            "2",
            "--out",
            "{out}",
            "--decisions",
            "{out}/decisions",
        ),
        {"commit-done": 3, "worker-episode": 40},
        needs=("policy",),
        quick=False,
    ),
    Scenario(
        "jcac-study",
        (
            "jcac-study",
            "--policy",
            "{policy}",
            "--calibration",
            "5",
            "--test",
            "3",
            "--workers",
            "2",
            "--out",
            "{out}",
            "--decisions",
            "{out}/decisions",
        ),
        {"commit-temp-written": 2, "worker-episode": 100},
        needs=("policy", "design"),
        start_from="design",
        quick=False,
    ),
    Scenario(
        "study",
        ("study", "stress", "--plan", "{out}.plan.json"),
        {"commit-done": 4, "worker-episode": 12},
        needs=("policy", "calibrated"),
        declare={
            "out": "{out}",
            "policy": "{policy}",
            "jcac": "{calibrated}/calibration_transformer.json",
            "tasks": "all",
            "episodes": 2,
            "conditions": ["nominal", "brightness@0.6"],
            "image_size": 28,
            "coverage_episodes": 2,
            "n_boot": 200,
            "workers": 2,
        },
        label="study stress",
        quick=False,
        atol=1e-5,
    ),
    Scenario(
        "study",
        ("study", "closed-loop-coverage", "--plan", "{out}.plan.json"),
        {"commit-done": 3, "worker-episode": 20},
        needs=("policy", "calibrated"),
        declare={
            "study": "closed-loop-coverage",
            "out": "{out}",
            "policy": "{policy}",
            "jcac": "{calibrated}/calibration_transformer.json",
            "calibration_decisions": "{calibrated}/decisions/calibration",
            "calibration_report": "{calibrated}/calibration_report.json",
            "stress_report": None,
            "context_monitor": None,
            "tasks": "all",
            "episodes": 2,
            "conditions": ["nominal", "delay@1"],
            "image_size": 28,
            "dev_episodes": 2,
            "dev_first_episode": 2,
            "curve_quantiles": [0.5],
            "workers": 2,
        },
        label="study closed-loop-coverage",
        quick=False,
        atol=1e-5,
    ),
    Scenario(
        "study",
        ("study", "on-policy-jcac", "--plan", "{out}.plan.json"),
        {"commit-done": 4, "worker-episode": 8},
        needs=("policy", "calibrated"),
        declare={
            "study": "on-policy-jcac",
            "out": "{out}",
            "policy": "{policy}",
            "jcac": "{calibrated}/calibration_transformer.json",
            "calibration_decisions": "{calibrated}/decisions/calibration",
            "tasks": "all",
            "split": "train",
            "conditions": ["nominal", "delay@1"],
            "window": 4,
            "episodes": 1,
            "first_episode": 0,
            "calibration_episodes": 4,
            "calibration_first_episode": 1,
            "test_episodes": 2,
            "test_first_episode": 6,
            "image_size": 28,
            "n_boot": 100,
            "workers": 2,
        },
        label="study on-policy-jcac",
        quick=False,
        atol=1e-5,
    ),
    Scenario(
        "study",
        ("study", "libero-safety", "--plan", "{out}.plan.json"),
        {"commit-done": 3, "worker-episode": 12},
        needs=("policy", "calibrated"),
        declare={
            "study": "libero-safety",
            "out": "{out}",
            "policy": "{policy}",
            "jcac": "{calibrated}/calibration_transformer.json",
            "tasks": "all",
            "episodes": 2,
            "rollouts": 1,
            "dev_episodes": 1,
            "dev_rollouts": 1,
            "windows": [5, 10],
            "image_size": 28,
            "n_boot": 100,
            "workers": 2,
        },
        label="study libero-safety",
        quick=False,
        atol=1e-5,
    ),
    Scenario(
        "study",
        ("study", "d1t", "--plan", "{out}.plan.json"),
        {"commit-done": 2, "worker-episode": 4},
        needs=("d1t_policy", "d1t_calibrated"),
        declare={
            "study": "d1t",
            "out": "{out}",
            "policy": "{d1t_policy}",
            "jcac": "{d1t_calibrated}/calibration_transformer.json",
            "context_monitor": "{d1t_calibrated}/context_shift",
            "episodes": 1,
            "image_size": 28,
            "n_boot": 100,
            "workers": 2,
        },
        label="study d1t",
        quick=False,
        atol=1e-5,
    ),
    Scenario(
        "study",
        ("study", "ablation", "--plan", "{out}.plan.json"),
        {"checkpoint-swapping": 3, "commit-done": 2},
        needs=("demos", "heldout"),
        declare={
            "study": "ablation",
            "out": "{out}",
            "data": "{demos}",
            "heldout": "{heldout}",
            "config": "tiny",
            "seeds": [0],
            "steps": 4,
            "batch_size": 4,
            "eval_episodes": 1,
            "n_boot": 100,
        },
        label="study ablation",
        quick=False,
        lockable=False,
    ),
    Scenario(
        "demo",
        ("demo", *TINY_DEMO, "--out", "{out}"),
        {"commit-done": 12, "checkpoint-swapping": 1, "worker-episode": 30},
        label="demo (tiny)",
        quick=False,
        atol=1e-5,
    ),
    Scenario(
        "eval",
        (
            "eval",
            "--suite",
            TOY,
            "--tasks",
            TOY_TASKS,
            "--episodes",
            "3",
            "--image-size",
            "28",
            "--workers",
            "2",
            "--out",
            "{out}",
        ),
        {"commit-temp-written": 3, "worker-episode": 25},
    ),
)


from fabrivla_rl.reproduce.compare import differences, partial_reads  # noqa: E402


# -- the workspace: inputs built once, uninterrupted ---------------------------------------
def _cli(argv, env=None, timeout=TIMEOUT_S) -> subprocess.CompletedProcess:
    """Run one command in its own session; its output goes to files, not pipes (workers orphaned by a kill
    would hold a pipe open), and whatever of the session is left afterwards is killed."""
    cmd = [sys.executable, "-m", "fabrivla_rl.cli", *argv, "--no-progress"]
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, start_new_session=True, stdout=out, stderr=err, text=True)
        left = 0
        try:
            proc.wait(timeout=timeout)
            left = _left_after(proc.pid)
        finally:
            try:  # workers a killed command left behind
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
        out.seek(0)
        err.seek(0)
        result = subprocess.CompletedProcess(cmd, proc.returncode, out.read(), err.read())
        result.workers_left = left
        return result


def _left_after(session: int, grace_s: float = 5.0) -> int:
    """How many processes of the command's session are still alive ``grace_s`` after it ended."""
    deadline = time.monotonic() + grace_s
    while True:
        left = [p for p in Path("/proc").iterdir() if p.name.isdigit() and _session_of(p) == session]
        if not left or time.monotonic() > deadline:
            return len(left)
        time.sleep(0.2)


def _session_of(proc: Path) -> int | None:
    try:
        fields = (proc / "stat").read_text().rsplit(")", 1)[1].split()
        return None if fields[0] == "Z" else int(fields[3])  # state, ppid, pgrp, session
    except (OSError, IndexError, ValueError):
        return None


def _base_env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FABRIVLA_FAULT")}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


@dataclass
class Workspace:
    root: Path
    inputs: dict[str, str] = field(default_factory=dict)
    servers: list = field(default_factory=list)

    def serve(self) -> str:
        """``fabrivla-rl serve`` of the toy policy + JCAC on a free loopback port, for the remote-policy cases."""
        argv = [
            "serve",
            "--policy",
            self.need("policy"),
            "--jcac",
            f"{self.need('calibrated')}/calibration_transformer.json",
        ]
        cmd = [sys.executable, "-m", "fabrivla_rl.cli", *argv, "--port", "0"]
        server = subprocess.Popen(
            cmd, cwd=ROOT, env=_base_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        line = server.stdout.readline()
        if not line.startswith("serving "):
            server.kill()
            raise RuntimeError(f"the harness's policy server did not start: {line}{server.stdout.read()[-400:]}")
        self.servers.append(server)
        return line.split(" on ", 1)[1].split()[0]

    def close(self) -> None:
        for server in self.servers:
            server.terminate()
            server.wait(timeout=30)

    def need(self, name: str) -> str:
        if name == "server" and name not in self.inputs:
            self.inputs[name] = self.serve()
        if name not in self.inputs:
            out = self.root / "inputs" / name
            if name in ("demos", "heldout"):
                argv = ["collect-demos", "--suite", TOY, "--tasks", TOY_TASKS, "--episodes", "3"]
                argv += ["--image-size", "28", "--out", str(out)] + (["--split", "dev"] if name == "heldout" else [])
                path = out
            elif name == "d1t_demos":
                argv = [
                    "collect-demos",
                    "--suite",
                    "d1t",
                    "--tasks",
                    "cube_to_tray",
                    "--episodes",
                    "2",
                    "--image-size",
                    "28",
                ]
                argv += ["--image-stride", "2", "--out", str(out)]
                path = out
            elif name == "d1t_policy":
                argv = ["train", "--data", self.need("d1t_demos"), "--config", "tiny", "--steps", "2"]
                argv += ["--batch-size", "4", "--out", str(out)]
                path = out / "checkpoint"
            elif name == "d1t_calibrated":  # design + calibration in one folder, context monitor included
                policy = self.need("d1t_policy")
                argv = ["jcac-design", "--policy", policy, "--tasks", "cube_to_tray", "--scale-fit", "8", "--dev", "5"]
                argv += ["--alpha", "0.2", "--image-size", "28", "--workers", "2", "--out", str(out)]
                argv += ["--decisions", str(out / "decisions")]
                result = _cli(argv, _base_env())
                if result.returncode:
                    raise RuntimeError(f"building the harness input {name} failed: {result.stderr.strip()[-400:]}")
                argv = ["jcac-study", "--policy", policy, "--calibration", "8", "--test", "3", "--workers", "2"]
                argv += ["--out", str(out), "--decisions", str(out / "decisions")]
                path = out
            elif name == "design":  # a finished jcac-design, decisions inside
                argv = ["jcac-design", "--policy", self.need("policy"), "--tasks", TOY_TASKS, "--scale-fit", "6"]
                argv += ["--dev", "4", "--alpha", "0.2", "--image-size", "28", "--workers", "2", "--out", str(out)]
                argv += ["--decisions", str(out / "decisions")]
                path = out
            elif name == "calibrated":  # the design, calibrated: a JCAC artifact
                shutil.copytree(self.need("design"), out, ignore=shutil.ignore_patterns(".writer.lock"))
                argv = ["jcac-study", "--policy", self.need("policy"), "--calibration", "5", "--test", "3"]
                argv += ["--workers", "2", "--out", str(out), "--decisions", str(out / "decisions")]
                path = out
            elif name == "policy":
                argv = ["train", "--data", self.need("demos"), "--config", "tiny", "--steps", "2"]
                argv += ["--batch-size", "4", "--out", str(out)]
                path = out / "checkpoint"
            else:
                raise KeyError(name)
            result = _cli(argv, _base_env())
            if result.returncode:
                raise RuntimeError(f"building the harness input {name} failed: {result.stderr.strip()[-400:]}")
            self.inputs[name] = str(path)
        return self.inputs[name]

    def start(self, scenario: Scenario, out: Path) -> None:
        if scenario.start_from:
            shutil.copytree(self.need(scenario.start_from), out, ignore=shutil.ignore_patterns(".writer.lock"))
        if scenario.declare:
            names = {n: self.need(n) for n in scenario.needs} | {"out": str(out)}
            plan = {k: v.format(**names) if isinstance(v, str) else v for k, v in scenario.declare.items()}
            path = Path(f"{out}.plan.json")
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(plan))
            result = _cli(["study", "declare", str(path)], _base_env()) if scenario.lockable else None
            if result is not None and result.returncode:
                raise RuntimeError(f"declaring the {scenario.name} plan failed: {result.stderr.strip()[-400:]}")

    def argv(self, scenario: Scenario, out: Path) -> list[str]:
        names = {n: self.need(n) for n in scenario.needs} | {"out": str(out)}
        return [a.format(**names) for a in scenario.argv]


# -- one case ---------------------------------------------------------------------------------
def run_case(ws: Workspace, scenario: Scenario, site: str, arrival: int, reference: Path) -> dict:
    out = ws.root / "cases" / re.sub(r"\W+", "_", f"{scenario.name}_{site}")
    shutil.rmtree(out, ignore_errors=True)
    argv = ws.argv(scenario, out)
    ws.start(scenario, out)
    t0 = time.perf_counter()
    killed = _cli(argv, _base_env() | {"FABRIVLA_FAULT": f"{site}@{arrival}"})
    row = {"command": scenario.name, "site": site, "arrival": arrival, "killed_rc": killed.returncode}
    row["killed"] = killed.returncode == -signal.SIGKILL
    row["workers_left"] = killed.workers_left  # processes of the killed command still alive 5 s later
    row["partial"] = partial_reads(out) if out.exists() else []
    resume = argv + ([scenario.resume_flag] if scenario.resume_flag else [])
    resumed = _cli(resume, _base_env())
    row["resumed_rc"] = resumed.returncode
    row["atol"] = scenario.atol
    row["differences"] = (
        differences(reference, out, scenario.atol) if resumed.returncode == 0 else [resumed.stderr.strip()[-300:]]
    )
    row["equal"] = row["killed"] and not row["partial"] and resumed.returncode == 0 and not row["differences"]
    row["equal"] = row["equal"] and not row["workers_left"]
    if killed.returncode not in (-signal.SIGKILL, 0):
        row["differences"].insert(0, f"the faulted run failed instead: {killed.stderr.strip()[-300:]}")
    row["seconds"] = round(time.perf_counter() - t0, 1)
    return row


def reference_run(ws: Workspace, scenario: Scenario) -> Path:
    out = ws.root / "reference" / re.sub(r"\W+", "_", scenario.name)
    if not out.exists():
        argv = ws.argv(scenario, out)
        ws.start(scenario, out)
        result = _cli(argv, _base_env())
        if result.returncode:
            raise RuntimeError(f"the uninterrupted {scenario.name} failed: {result.stderr.strip()[-400:]}")
    return out


def all_cases(scenarios=SCENARIOS) -> list[tuple[Scenario, str, int]]:
    return [(s, site, n) for s in scenarios for site, n in s.sites.items()]


def sample_cases(k: int, seed: str | int, quick_only: bool = False) -> list[tuple[Scenario, str, int]]:
    """``k`` cases drawn with ``seed`` (CI: the commit), at most one per scenario while they last."""
    cases = all_cases([s for s in SCENARIOS if s.quick or not quick_only])
    random.Random(str(seed)).shuffle(cases)
    picked, seen = [], set()
    for case in cases:
        if case[0].name not in seen:
            picked.append(case)
            seen.add(case[0].name)
    return picked[:k]


def run(cases, root: Path, progress=print) -> list[dict]:
    ws = Workspace(root)
    rows = []
    try:
        for scenario, site, arrival in cases:
            reference = reference_run(ws, scenario)
            row = run_case(ws, scenario, site, arrival, reference)
            progress(f"{row['command']:28s} {site:24s} equal={'yes' if row['equal'] else 'NO'} ({row['seconds']} s)")
            rows.append(row)
    finally:
        ws.close()
    return rows


def markdown(rows: list[dict]) -> str:
    lines = [
        "| command | killed at (arrival) | killed | no worker left | nothing partial read | resumed "
        "| equal to uninterrupted (tolerance) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['command']} | `{r['site']}` (#{r['arrival']}) | {'yes' if r['killed'] else 'no'} | "
            f"{'yes' if not r.get('workers_left') else 'no'} | "
            f"{'yes' if not r['partial'] else 'no'} | {'yes' if r['resumed_rc'] == 0 else 'no'} | "
            f"{('yes' if r['equal'] else 'no: ' + '; '.join(r['differences'][:2]))}"
            f"{' (floats within ' + format(r['atol'], 'g') + ')' if r.get('atol') else ' (bit for bit)'} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sample", type=int, default=0, help="run this many seeded cases (0: all)")
    parser.add_argument("--seed", default="0", help="the sample's seed (CI: the commit)")
    parser.add_argument("--only", default="", help="comma list of commands to run (default: all)")
    parser.add_argument("--out", default="benchmarks/results/chaos.json")
    parser.add_argument("--keep", action="store_true", help="keep the work directory (to inspect a difference)")
    args = parser.parse_args()
    cases = sample_cases(args.sample, args.seed) if args.sample else all_cases()
    if args.only:
        keep = set(args.only.split(","))
        cases = [c for c in cases if c[0].command in keep or c[0].name in keep]
    root = Path(tempfile.mkdtemp(prefix="chaos_", dir=ROOT / "runs" if (ROOT / "runs").exists() else None))
    t0 = time.perf_counter()
    try:
        rows = run(cases, root)
    finally:
        if args.keep:
            print(f"work directory kept: {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)
    result = {
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()},
        "seconds": round(time.perf_counter() - t0, 1),
        "rows": rows,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(markdown(rows))
    sys.exit(0 if all(r["equal"] for r in rows) else 1)


if __name__ == "__main__":
    main()
