"""Simulated suites as TorchRL environments, and the decision-level chunk executor.

Importing this package loads the suite protocol and registry only: no simulator and no
TorchRL. The executor and env factories (which import TorchRL) load on first use.
"""

from fabrivla_rl.envs.seeds import SPLITS, split_range
from fabrivla_rl.envs.suite import DEFAULT_SUITE, SUITES, Embodiment, Layouts, Suite, get_suite, load_reference

_LAZY = {
    "ChunkExecutor": "fabrivla_rl.envs.executor",
    "ControlStepEnv": "fabrivla_rl.envs.executor",
    "RecordExecutedAction": "fabrivla_rl.envs.executor",
    "make_control_env": "fabrivla_rl.envs.factory",
    "make_decision_env": "fabrivla_rl.envs.factory",
    "make_parallel_env": "fabrivla_rl.envs.factory",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'fabrivla_rl.envs' has no attribute {name!r}")


__all__ = ["DEFAULT_SUITE", "SPLITS", "SUITES", "Embodiment", "Layouts", "Suite", "get_suite", "load_reference", "split_range",
           *_LAZY]  # fmt: skip
