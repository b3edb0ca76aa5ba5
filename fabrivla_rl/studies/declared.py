"""What every declared study shares: its plan base, the fingerprints it locks, the lock, and the kinds.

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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import ClassVar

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
        "fabrivla_rl.studies.stress.plan:StressPlan",
        "fabrivla_rl.studies.stress.run:run_stress",
        "stress_report.md",
    ),
    "closed-loop-coverage": StudyKind(
        "fabrivla_rl.studies.closed_loop.plan:ClosedLoopPlan",
        "fabrivla_rl.studies.closed_loop.run:run_closed_loop",
        "closed_loop_report.md",
    ),
    "on-policy-jcac": StudyKind(
        "fabrivla_rl.studies.on_policy.plan:OnPolicyPlan",
        "fabrivla_rl.studies.on_policy.run:run_on_policy",
        "on_policy_report.md",
    ),
    "libero-safety": StudyKind(
        "fabrivla_rl.studies.libero_safety.plan:LiberoSafetyPlan",
        "fabrivla_rl.studies.libero_safety.run:run_libero_safety",
        "libero_safety_report.md",
    ),
    "d1t": StudyKind(
        "fabrivla_rl.studies.d1t.plan:D1TDeploymentPlan",
        "fabrivla_rl.studies.d1t.run:run_d1t_deployment",
        "d1t_report.md",
    ),
    "ablation": StudyKind(
        "fabrivla_rl.studies.ablation.plan:AblationPlan",
        "fabrivla_rl.studies.ablation.run:run_ablation",
        "ablation_report.md",
        lockable=False,
    ),
}


@dataclass(frozen=True)
class DeclaredPlan:
    """What every declared study's plan holds: a frozen policy + JCAC set, tasks, episodes, conditions.

    A study kind subclasses it (its ``STUDY`` name, its own settings, ``LOCATIONS`` for its
    further paths, ``POST_HOC`` for analysis settings added after its first declaration,
    ``artifact_fingerprints`` for further frozen inputs).

    Examples:
        >>> plan = DeclaredPlan("runs/stress", "artifact:reference_policy_v3/checkpoint",
        ...                     "artifacts/jcac_mt10_v3_mw312/calibration_transformer.json", conditions=("nominal", "delay@1"))
        >>> plan.fingerprint() == DeclaredPlan(**{**plan.to_dict(), "workers": 1}).fingerprint()  # how to run
        True
        >>> plan.fingerprint() == DeclaredPlan(**{**plan.to_dict(), "out": "elsewhere"}).fingerprint()  # where
        True
    """

    out: str
    policy: str
    jcac: str
    tasks: str = "mt10"
    episodes: int = 4  # per task and condition
    conditions: tuple[str, ...] = ("nominal",)
    split: str = "eval"
    first_episode: int = 0
    image_size: int = 112
    first_k: int = 5
    coverage_episodes: int = 10  # expert-state decisions per task, per static condition (test split)
    max_episode_steps: int | None = None  # closed-loop horizon in control steps (None: the suite's)
    n_boot: int = 2000
    seed: int = 0
    workers: int = 2  # how to run, not what: outside the fingerprint
    description: str = ""
    extra: dict = field(default_factory=dict)  # free-form notes (why these parameters)

    def __post_init__(self):
        if "nominal" not in self.conditions:
            raise ConfigurationError("a stress plan needs the clean condition 'nominal' to compare against")
        if self.episodes < 1 or self.coverage_episodes < 0:
            raise ConfigurationError("episodes must be >= 1 and coverage_episodes >= 0")
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ConfigurationError(f"max_episode_steps must be >= 1, got {self.max_episode_steps}")
        from fabrivla_rl.envs.conditions import check_condition

        for condition in self.conditions:
            check_condition(condition)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["conditions"] = list(self.conditions)
        return d

    #: The study a plan file declares with its ``"study"`` entry (absent: a stress study).
    STUDY: ClassVar[str] = ""
    #: Settings that say where something is, not what: outside the plan fingerprint. What they
    #: name is locked by content (the policy's and the calibration's fingerprints,
    #: :meth:`artifact_fingerprints`) or checked against a locked artifact when read.
    LOCATIONS: ClassVar[tuple[str, ...]] = ("out", "policy", "jcac")
    #: Settings outside the plan fingerprint besides how to run (workers) and notes: analysis
    #: settings a study kind added after its first declaration (the report names them post hoc).
    POST_HOC: ClassVar[tuple[str, ...]] = ()

    def artifact_fingerprints(self) -> dict[str, str]:
        """Digests of further frozen artifacts the study reads (locked beside policy and calibration)."""
        return {}

    def run_plan(self, suite: str):
        """The plan's closed-loop episodes: its tasks x episodes x conditions on its split, in order."""
        from fabrivla_rl.collectors import build_plan

        return build_plan(
            suite,
            self.tasks,
            self.episodes,
            splits=(self.split,),
            conditions=self.conditions,
            first_episode=self.first_episode,
        )

    def collect_config(self, **overrides):
        """How this plan's closed-loop episodes are collected (every study kind runs through this)."""
        from fabrivla_rl.collectors import CollectConfig

        settings = dict(
            image_size=self.image_size,
            workers=self.workers,
            first_k=self.first_k,
            max_episode_steps=self.max_episode_steps,
        )
        return CollectConfig(**{**settings, **overrides})

    def fingerprint(self) -> str:
        """A digest of the settings that decide the result (not paths, not how to run, not notes)."""
        return _digest(self, (*SKIPPED, *self.POST_HOC, *self.LOCATIONS))

    @classmethod
    def load(cls, path: str | Path, data: dict | None = None) -> DeclaredPlan:
        """The plan in ``path`` (``data``: its contents, when already read)."""
        data = dict(read_plan_file(path) if data is None else data)
        study = data.pop("study", "stress")
        if study != cls.STUDY:
            raise ConfigurationError(f"{path} declares a '{study}' study, not a '{cls.STUDY}' one")
        try:
            return cls(**{**data, "conditions": tuple(data.get("conditions", ("nominal",)))})
        except TypeError as err:
            raise ConfigurationError(f"{path}: {err}") from err


#: Outside every plan fingerprint: how to run (workers) and free-form notes.
SKIPPED = ("workers", "description", "extra")


def _digest(plan, skip) -> str:
    what = {k: v for k, v in plan.to_dict().items() if k not in skip}
    if what.get("max_episode_steps") is None:  # the suite's horizon: plans declared before the setting
        what.pop("max_episode_steps", None)
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:16]


def monitor_digest(path: str | Path) -> str:
    """A digest of a context-shift monitor's directory (a frozen input some studies lock)."""
    from fabrivla_rl.data.atomic import directory_digest

    if not Path(path, "monitor.json").exists():
        raise DataError(
            f"no context-shift monitor in {path}: 'fabrivla-rl jcac-study' writes one into <out>/context_shift"
        )
    return directory_digest(Path(path))[:16]


def path_fingerprint(plan) -> str:
    """The plan fingerprint's first rule (paths included), kept to verify the locks declared under it."""
    return _digest(plan, (*SKIPPED, *plan.POST_HOC))


def _resolve(reference: str):
    module, _, attr = reference.partition(":")
    return getattr(importlib.import_module(module), attr)


def read_plan_file(path: str | Path) -> dict:
    """A study plan file's contents (JSON, or YAML when PyYAML is installed)."""
    return read_settings_file(path, "study plan")


def calibration_fingerprint(artifact: str, head_dir: Path) -> str:
    """A digest of the JCAC artifact and its scale head's files (:func:`~fabrivla_rl.policies.loading.jcac_digest`)."""
    from fabrivla_rl.policies.loading import jcac_digest

    return jcac_digest(artifact, head_dir)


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
    """Write ``<out>/lock.json`` with ``lock``, or refuse to go on if its fingerprints differ from it.

    A lock declared under the first fingerprint rule (paths included) is verified against that
    rule and moved to the content rule first (:func:`migrated_lock`), so a moved study still runs.
    """
    out = Path(plan.out)
    path = out / LOCK_FILE
    if path.exists():
        old = json.loads(path.read_text())
        migrated = old if old.get("rule") == CONTENT_RULE else migrated_lock(plan, old, lock, path)
        before = migrated["fingerprints"]
        changed = [k for k in lock if before.get(k) != lock[k]]
        if changed:
            details = ", ".join(f"{k}: {before.get(k)} -> {lock[k]}" for k in changed)
            raise DataError(
                f"the {' and the '.join(changed)} changed since this study was declared in {path} "
                f"({details}); declare a new study in another directory"
            )
        if migrated is not old:
            path.write_text(json.dumps(migrated, indent=2))
            move = migrated["migration"]["plan"]
            say(f"moved the lock in {path} to content fingerprints: plan {move['from']} -> {move['to']}")
        return migrated
    out.mkdir(parents=True, exist_ok=True)
    record = {"rule": CONTENT_RULE, "fingerprints": lock, "plan": plan.to_dict()}
    path.write_text(json.dumps(record, indent=2))
    say(
        f"declared the study in {path}: policy {lock['policy']}, calibration {lock['calibration']}, plan {lock['plan']}"
    )
    return record


#: The lock's fingerprint rule: plan settings only, what the paths name locked by content.
CONTENT_RULE = "content"


def migrated_lock(plan, old: dict, lock: dict, path: Path) -> dict:
    """``old`` (declared under the path rule) under the content rule, after checking it verifies.

    The plan it recorded must fingerprint, under the old rule, to the plan fingerprint it holds;
    its content fingerprint replaces that one, and the digests of artifacts a plan kind locks
    since (e.g. the closed-loop study's context monitor) are taken from ``lock``, the current
    ones. The old fingerprint and plan stay in the lock's ``migration`` entry.
    """
    recorded = old["plan"]
    try:
        declared = type(plan).load(path, {"study": plan.STUDY, **recorded})
    except ConfigurationError as err:
        raise DataError(f"{path}: the plan it recorded no longer loads ({err}); declare a new study") from err
    before = old["fingerprints"]
    if path_fingerprint(declared) != before["plan"]:
        raise DataError(f"{path} does not verify: its recorded plan does not fingerprint to {before['plan']}")
    added = {k: v for k, v in lock.items() if k not in before and k != "plan"}
    fingerprints = {**before, "plan": declared.fingerprint(), **added}
    return {
        "rule": CONTENT_RULE,
        "fingerprints": fingerprints,
        "plan": plan.to_dict(),
        "migration": {
            "rule": "path -> content",
            "plan": {"from": before["plan"], "to": fingerprints["plan"]},
            "added": added,
            "recorded_plan": recorded,
        },
    }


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
