"""Simulated suites as TorchRL environments, and the decision-level chunk executor."""

from fabrivla_rl.envs.executor import ChunkExecutor
from fabrivla_rl.envs.factory import make_decision_env, make_parallel_env
from fabrivla_rl.envs.metaworld_env import MetaWorldEnv
from fabrivla_rl.envs.mt50 import INSTRUCTIONS, TASKS, TIERS, mt50_average, tier_scores
from fabrivla_rl.envs.seeds import SPLITS, split_range

__all__ = [
    "ChunkExecutor",
    "INSTRUCTIONS",
    "MetaWorldEnv",
    "SPLITS",
    "TASKS",
    "TIERS",
    "make_decision_env",
    "make_parallel_env",
    "mt50_average",
    "split_range",
    "tier_scores",
]
