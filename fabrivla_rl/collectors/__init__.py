"""Collection: expert demonstrations, and closed-loop runs of a plan into decision/episode buffers."""

from fabrivla_rl.collectors.closed_loop_collector import CollectConfig, collect
from fabrivla_rl.collectors.demos import DemoConfig, collect_demos
from fabrivla_rl.collectors.plan import PlanItem, RunPlan, build_plan, check_plan
from fabrivla_rl.data import DemoDataset, EpisodeRow, RunBuffer

__all__ = [
    "CollectConfig",
    "DemoConfig",
    "DemoDataset",
    "EpisodeRow",
    "PlanItem",
    "RunBuffer",
    "RunPlan",
    "build_plan",
    "check_plan",
    "collect",
    "collect_demos",
]
