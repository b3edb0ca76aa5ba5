"""The stress study's plan (§5.3): one frozen policy + JCAC set, clean and perturbed closed loop.

A study plan (JSON, or YAML) declares everything that decides the result: the policy
checkpoint, the JCAC artifact, the tasks, episodes per task and condition, the seed split,
the conditions (clean + perturbations, with their parameters), and the expert-state
decisions used for coverage under static perturbations. Declaring it
(``fabrivla-rl study declare PLAN``, or the first run) writes ``<out>/lock.json``
(:mod:`fabrivla_rl.studies.declared`); the closed-loop episodes of every condition go into one
resumable run buffer (``<out>/run``); the report is :func:`fabrivla_rl.studies.stress.report.stress_report`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from fabrivla_rl.studies.declared import DeclaredPlan


@dataclass(frozen=True)
class StressPlan(DeclaredPlan):
    """A declared stress study: the shared plan, nothing added.

    Examples:
        >>> plan = StressPlan("runs/stress", "artifact:reference_policy_v3/checkpoint",
        ...                   "artifacts/jcac_mt10_v3_mw312/calibration_transformer.json", episodes=4, conditions=("nominal", "delay@1"))
        >>> plan.fingerprint() == StressPlan(**{**plan.to_dict(), "workers": 1}).fingerprint()  # workers do not count
        True
    """

    STUDY: ClassVar[str] = "stress"
