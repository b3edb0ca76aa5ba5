"""Collection: expert demonstrations, and closed-loop runs of a plan into decision/episode buffers."""

from fabrivla_rl.collectors.closed_loop_collector import CollectConfig, collect
from fabrivla_rl.collectors.demo_dataset import DemoDataset
from fabrivla_rl.collectors.demos import DemoConfig, collect_demos
from fabrivla_rl.collectors.plan import PlanItem, RunPlan
from fabrivla_rl.collectors.run_buffer import EpisodeRow, RunBuffer

__all__ = ["CollectConfig", "DemoConfig", "DemoDataset", "EpisodeRow", "PlanItem", "RunBuffer", "RunPlan",
           "collect", "collect_demos"]
