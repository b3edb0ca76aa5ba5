"""Collection: expert demonstrations, and closed-loop runs of a plan into decision/episode buffers.

The names load lazily (PEP 562): ``fabrivla_rl.collectors.config`` and the plan types stay light
for the command line; the collectors load torch and the simulators when first used.
"""

import importlib

_WHERE = {
    "CollectConfig": "fabrivla_rl.collectors.config",
    "collect": "fabrivla_rl.collectors.closed_loop_collector",
    "DemoConfig": "fabrivla_rl.collectors.demo_config",
    "collect_demos": "fabrivla_rl.collectors.demos",
    "PlanItem": "fabrivla_rl.collectors.plan",
    "RunPlan": "fabrivla_rl.collectors.plan",
    "build_plan": "fabrivla_rl.collectors.plan",
    "check_plan": "fabrivla_rl.collectors.plan",
    "DemoDataset": "fabrivla_rl.data",
    "EpisodeRow": "fabrivla_rl.data",
    "RunBuffer": "fabrivla_rl.data",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'fabrivla_rl.collectors' has no attribute {name!r}")
    return getattr(importlib.import_module(_WHERE[name]), name)
