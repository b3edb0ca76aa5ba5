"""The stress study (§5.3): one frozen policy + JCAC set, clean and perturbed closed loop (``study`` commands).

A study plan (JSON, or YAML when PyYAML is installed) declares everything that decides
the result: the policy checkpoint, the JCAC artifact, the tasks, episodes per task and
condition, the seed split, the conditions (clean + perturbations, with their
parameters), and the expert-state decisions used for coverage under static
perturbations. Declaring it (``fabrivla-rl study declare PLAN``, or the first run) writes
``<out>/lock.json`` with the fingerprints of policy, calibration and plan; every later run
refuses to go on if one of them changed. The closed-loop episodes of every condition go
into one resumable run buffer (``<out>/run``); the report is
:func:`fabrivla_rl.studies.stress.stress_report`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import ClassVar

from fabrivla_rl.errors import ConfigurationError, DataError

LOCK_FILE = "lock.json"


@dataclass(frozen=True)
class StressPlan:
    """A declared stress study.

    Examples:
        >>> plan = StressPlan("docs/stress", "docs/reference_policy/checkpoint",
        ...                   "docs/jcac_mt10/calibration_transformer.json", episodes=4, conditions=("nominal", "delay@1"))
        >>> plan.fingerprint() == StressPlan(**{**plan.to_dict(), "workers": 1}).fingerprint()  # workers do not count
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
        from fabrivla_rl.envs.conditions import check_condition

        for condition in self.conditions:
            check_condition(condition)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["conditions"] = list(self.conditions)
        return d

    #: The study a plan file declares with its ``"study"`` entry (absent: a stress study).
    STUDY: ClassVar[str] = "stress"
    #: Settings outside the plan fingerprint besides how to run (workers) and notes: analysis
    #: settings a study kind added after its first declaration (the report names them post hoc).
    POST_HOC: ClassVar[tuple[str, ...]] = ()

    def artifact_fingerprints(self) -> dict[str, str]:
        """Digests of further frozen artifacts the study reads (locked beside policy and calibration)."""
        return {}

    def fingerprint(self) -> str:
        skip = ("workers", "description", "extra", *self.POST_HOC)
        what = {k: v for k, v in self.to_dict().items() if k not in skip}
        return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:16]

    @classmethod
    def load(cls, path: str | Path, data: dict | None = None) -> StressPlan:
        """The plan in ``path`` (``data``: its contents, when already read)."""
        data = dict(read_plan_file(path) if data is None else data)
        study = data.pop("study", "stress")
        if study != cls.STUDY:
            raise ConfigurationError(f"{path} declares a '{study}' study, not a '{cls.STUDY}' one")
        try:
            return cls(**{**data, "conditions": tuple(data.get("conditions", ("nominal",)))})
        except TypeError as err:
            raise ConfigurationError(f"{path}: {err}") from err


def read_plan_file(path: str | Path) -> dict:
    """A study plan file's contents (JSON, or YAML when PyYAML is installed)."""
    path = Path(path)
    try:
        text = path.read_text()
        if path.suffix in (".yaml", ".yml"):
            import yaml  # only YAML plans need it

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except ImportError:
        raise ConfigurationError(f"{path}: YAML plans need PyYAML (pip install pyyaml); or write it as JSON") from None
    except (OSError, ValueError) as err:
        raise ConfigurationError(f"cannot read the study plan {path}: {err}") from err
    if not isinstance(data, dict):
        raise ConfigurationError(f"{path}: a study plan is a mapping of settings")
    return data


def load_study_plan(path: str | Path) -> StressPlan:
    """The plan of any study, by the file's ``"study"`` entry (``stress``, ``closed-loop-coverage``, ``libero-safety``, ``d1t``)."""
    from fabrivla_rl.pipelines.closed_loop import ClosedLoopPlan
    from fabrivla_rl.pipelines.d1t_deployment import D1TDeploymentPlan
    from fabrivla_rl.pipelines.libero_safety import LiberoSafetyPlan

    kinds = {cls.STUDY: cls for cls in (StressPlan, ClosedLoopPlan, LiberoSafetyPlan, D1TDeploymentPlan)}
    data = read_plan_file(path)
    study = data.get("study", "stress")
    if study not in kinds:
        raise ConfigurationError(f"{path}: unknown study '{study}'; choose {' or '.join(kinds)}")
    return kinds[study].load(path, data)


def calibration_fingerprint(artifact: str, head_dir: Path) -> str:
    """A digest of the JCAC artifact and its scale head's files."""
    from fabrivla_rl.data.atomic import directory_digest

    h = hashlib.sha256(Path(artifact).read_bytes())
    h.update(directory_digest(head_dir).encode())
    return h.hexdigest()[:16]


def fingerprints(plan: StressPlan, frozen=None) -> dict:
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


def declare(plan: StressPlan, say=print) -> dict:
    """Write ``<out>/lock.json`` (or check it): the fingerprints of policy, calibration and plan."""
    return _check_lock(plan, fingerprints(plan), say)


def _check_lock(plan: StressPlan, lock: dict, say) -> dict:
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


def run_stress(plan: StressPlan, *, progress: bool = True, say=print) -> dict:
    """Declare (or check) the study, collect every condition (resumable), write the report."""
    import time

    from fabrivla_rl.collectors import CollectConfig, build_plan
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.policies.loading import load_collection_policy
    from fabrivla_rl.studies.stress import coverage_under_conditions, stress_report

    t0 = time.perf_counter()
    frozen = load_collection_policy(plan.policy)  # without JCAC: the lock's identity, the expert-state queries
    lock = fingerprints(plan, frozen)
    _check_lock(plan, lock, say)  # before anything runs
    loaded = load_collection_policy(plan.policy, jcac=plan.jcac)
    run_plan_ = build_plan(
        loaded.suite,
        plan.tasks,
        plan.episodes,
        splits=(plan.split,),
        conditions=plan.conditions,
        first_episode=plan.first_episode,
    )
    config = CollectConfig(image_size=plan.image_size, workers=plan.workers, first_k=plan.first_k)
    run_plan(run_plan_, Path(plan.out) / "run", loaded, config, progress=progress, say=say)
    coverage = coverage_under_conditions(plan, frozen, progress=progress, say=say)
    report = stress_report(plan, lock, coverage, seconds=time.perf_counter() - t0)
    say(f"stress study done in {time.perf_counter() - t0:.0f} s; report in {plan.out}/stress_report.md")
    return report
