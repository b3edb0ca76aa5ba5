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

from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.pipelines.declared import lock_and_load, read_plan_file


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
    STUDY: ClassVar[str] = "stress"
    #: Settings outside the plan fingerprint besides how to run (workers) and notes: analysis
    #: settings a study kind added after its first declaration (the report names them post hoc).
    POST_HOC: ClassVar[tuple[str, ...]] = ()

    def artifact_fingerprints(self) -> dict[str, str]:
        """Digests of further frozen artifacts the study reads (locked beside policy and calibration)."""
        return {}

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
        skip = ("workers", "description", "extra", *self.POST_HOC)
        what = {k: v for k, v in self.to_dict().items() if k not in skip}
        if what.get("max_episode_steps") is None:  # the suite's horizon: plans declared before the setting
            what.pop("max_episode_steps", None)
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


def run_stress(plan: StressPlan, *, progress: bool = True, say=print) -> dict:
    """Declare (or check) the study, collect every condition (resumable), write the report."""
    import time

    from fabrivla_rl.collectors import build_plan
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.studies.stress import coverage_under_conditions, stress_report

    t0 = time.perf_counter()
    study = lock_and_load(plan, say)
    loaded = study.policy
    run_plan_ = build_plan(
        loaded.suite,
        plan.tasks,
        plan.episodes,
        splits=(plan.split,),
        conditions=plan.conditions,
        first_episode=plan.first_episode,
    )
    config = plan.collect_config()
    run_plan(run_plan_, Path(plan.out) / "run", loaded, config, progress=progress, say=say)
    coverage = coverage_under_conditions(plan, study.frozen, progress=progress, say=say)
    report = stress_report(plan, study.fingerprints, coverage, seconds=time.perf_counter() - t0)
    say(f"stress study done in {time.perf_counter() - t0:.0f} s; report in {plan.out}/stress_report.md")
    return report
