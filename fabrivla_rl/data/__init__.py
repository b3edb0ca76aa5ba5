"""Storage: crash-safe commits, demonstration datasets, run buffers, run plans, decision tables.

Every stage reads and writes through this package, and it imports none of them (no
simulator, no collector, no policy), so policies, JCAC and studies load their inputs
without pulling in the collection machinery. Storage schema 2 is suite-agnostic: plans
and episode rows carry suite and task names, ``run.json`` and dataset manifests carry the
task table. Schema-1 directories are converted by :func:`~fabrivla_rl.data.migrate.migrate`.
"""

from fabrivla_rl.data.demo_dataset import DemoDataset, EpisodeRecord
from fabrivla_rl.data.plan import PlanItem, RunPlan
from fabrivla_rl.data.run_buffer import EpisodeRow, RunBuffer

__all__ = ["DemoDataset", "EpisodeRecord", "EpisodeRow", "PlanItem", "RunBuffer", "RunPlan"]
