"""Collection: expert demonstrations now; closed-loop policy rollouts build on the same format."""

from fabrivla_rl.collectors.demo_dataset import DemoDataset
from fabrivla_rl.collectors.demos import DemoConfig, collect_demos

__all__ = ["DemoConfig", "DemoDataset", "collect_demos"]
