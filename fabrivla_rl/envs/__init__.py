"""Simulated suites as TorchRL environments, and the decision-level chunk executor.

Importing this package loads the suite protocol and registry only: no simulator and no
TorchRL. The executor and env factories (which import TorchRL) load on first use.
"""

from fabrivla_rl._lazy import lazy_getattr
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

__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = [
    "DEFAULT_SUITE",
    "SPLITS",
    "SUITES",
    "Embodiment",
    "Layouts",
    "Suite",
    "get_suite",
    "load_reference",
    "split_range",
    *_LAZY,
]
