"""What every declared study shares: its plan file, the fingerprints it locks, the lock, and the kinds.

A study plan (JSON or YAML) declares everything that decides a result. Declaring it
(``fabrivla-rl study declare PLAN``, or the first run) writes ``<out>/lock.json`` with the
fingerprints of the policy, the calibration, the plan and any further frozen artifact; every
later run refuses to go on if one of them changed. The kinds a plan's ``"study"`` entry can
name are listed once, in :data:`STUDY_KINDS`, as ``"module:attr"`` references (the CLI reads
them; a study module is imported only when its kind is used).
"""

from __future__ import annotations

import hashlib
import importlib
import json
from dataclasses import dataclass
from pathlib import Path

from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.options import read_settings_file

LOCK_FILE = "lock.json"


@dataclass(frozen=True)
class StudyKind:
    """One kind of declared study: its plan class, the function that runs it, its report.

    Examples:
        >>> STUDY_KINDS["stress"].report
        'stress_report.md'
    """

    plan: str  # "module:Class" with a ``load(path, data=None)`` class method
    run: str  # "module:function" taking (plan, *, progress, say)
    report: str  # the Markdown report the run writes into the plan's out
    lockable: bool = True  # declared with a lock (the ablation trains its variants and has none)

    def plan_class(self):
        return _resolve(self.plan)

    def run_function(self):
        return _resolve(self.run)


STUDY_KINDS: dict[str, StudyKind] = {
    "stress": StudyKind(
        "fabrivla_rl.pipelines.stress:StressPlan", "fabrivla_rl.pipelines.stress:run_stress", "stress_report.md"
    ),
    "closed-loop-coverage": StudyKind(
        "fabrivla_rl.pipelines.closed_loop:ClosedLoopPlan",
        "fabrivla_rl.pipelines.closed_loop:run_closed_loop",
        "closed_loop_report.md",
    ),
    "libero-safety": StudyKind(
        "fabrivla_rl.pipelines.libero_safety:LiberoSafetyPlan",
        "fabrivla_rl.pipelines.libero_safety:run_libero_safety",
        "libero_safety_report.md",
    ),
    "d1t": StudyKind(
        "fabrivla_rl.pipelines.d1t_deployment:D1TDeploymentPlan",
        "fabrivla_rl.pipelines.d1t_deployment:run_d1t_deployment",
        "d1t_report.md",
    ),
    "ablation": StudyKind(
        "fabrivla_rl.pipelines.ablation:AblationPlan",
        "fabrivla_rl.pipelines.ablation:run_ablation",
        "ablation_report.md",
        lockable=False,
    ),
}


def _resolve(reference: str):
    module, _, attr = reference.partition(":")
    return getattr(importlib.import_module(module), attr)


def read_plan_file(path: str | Path) -> dict:
    """A study plan file's contents (JSON, or YAML when PyYAML is installed)."""
    return read_settings_file(path, "study plan")


def calibration_fingerprint(artifact: str, head_dir: Path) -> str:
    """A digest of the JCAC artifact and its scale head's files."""
    from fabrivla_rl.data.atomic import directory_digest

    h = hashlib.sha256(Path(artifact).read_bytes())
    h.update(directory_digest(head_dir).encode())
    return h.hexdigest()[:16]


def fingerprints(plan, frozen=None) -> dict:
    """What the lock holds: the digests of the policy checkpoint, the JCAC artifact + head, and the plan.

    ``frozen``: the plan's policy, already loaded without JCAC (else it is loaded here).
    """
    from fabrivla_rl.policies.jcac import Calibration
    from fabrivla_rl.policies.loading import jcac_head_dir, load_collection_policy

    head_dir = jcac_head_dir(plan.jcac, Calibration.load(plan.jcac))
    frozen = frozen or load_collection_policy(plan.policy)
    return {
        "policy": frozen.fingerprint,
        "calibration": calibration_fingerprint(plan.jcac, head_dir),
        "plan": plan.fingerprint(),
        **plan.artifact_fingerprints(),
    }


def declare(plan, say=print) -> dict:
    """Write ``<out>/lock.json`` (or check it): the fingerprints of policy, calibration and plan."""
    return check_lock(plan, fingerprints(plan), say)


def check_lock(plan, lock: dict, say=print) -> dict:
    """Write ``<out>/lock.json`` with ``lock``, or refuse to go on if its fingerprints differ from it."""
    out = Path(plan.out)
    path = out / LOCK_FILE
    if path.exists():
        old = json.loads(path.read_text())
        before = old["fingerprints"]
        changed = [k for k in lock if before.get(k) != lock[k]]
        if changed:
            details = ", ".join(f"{k}: {before.get(k)} -> {lock[k]}" for k in changed)
            raise DataError(
                f"the {' and the '.join(changed)} changed since this study was declared in {path} "
                f"({details}); declare a new study in another directory"
            )
        return old
    out.mkdir(parents=True, exist_ok=True)
    record = {"fingerprints": lock, "plan": plan.to_dict()}
    path.write_text(json.dumps(record, indent=2))
    say(
        f"declared the study in {path}: policy {lock['policy']}, calibration {lock['calibration']}, plan {lock['plan']}"
    )
    return record


@dataclass(frozen=True)
class LockedStudy:
    """A declared study's policy, loaded once it has passed its lock (see :func:`lock_and_load`).

    Examples:
        >>> study = lock_and_load(plan)  # doctest: +SKIP
        >>> study.fingerprints["policy"] == study.frozen.fingerprint  # doctest: +SKIP
        True
    """

    frozen: object  # the policy without JCAC: the lock's identity and the expert-state queries
    policy: object  # the same policy with the plan's JCAC set in the loop: what the closed loop runs
    record: dict  # the lock file's contents: fingerprints and plan

    @property
    def fingerprints(self) -> dict:
        return self.record["fingerprints"]


def lock_and_load(plan, say=print, *, suite: str | None = None) -> LockedStudy:
    """Check (or write) the plan's lock before anything runs, then load its policy with JCAC.

    ``suite``: the suite the plan's policy must be for (a study written for one suite refuses others).
    """
    from fabrivla_rl.policies.loading import load_collection_policy

    frozen = load_collection_policy(plan.policy)
    if suite is not None and frozen.suite != suite:
        raise ConfigurationError(f"{plan.policy} is a policy for suite '{frozen.suite}', not '{suite}'")
    record = check_lock(plan, fingerprints(plan, frozen), say)
    return LockedStudy(frozen, load_collection_policy(plan.policy, jcac=plan.jcac), record)


def load_study_plan(path: str | Path, kind: str | None = None):
    """The plan in ``path``, of the kind its ``"study"`` entry names (absent: ``stress``), or of ``kind``."""
    data = read_plan_file(path)
    study = kind or data.get("study", "stress")
    if study not in STUDY_KINDS:
        raise ConfigurationError(f"{path}: unknown study '{study}'; choose {', '.join(STUDY_KINDS)}")
    return STUDY_KINDS[study].plan_class().load(path, data)
