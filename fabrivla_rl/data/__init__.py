"""Storage: crash-safe commits, demonstration datasets, run buffers, run plans, decision tables.

Every stage reads and writes through this package, and it imports none of them (no
simulator, no collector, no policy), so policies, JCAC and studies load their inputs
without pulling in the collection machinery. Storage schema 2 is suite-agnostic: plans
and episode rows carry suite and task names, ``run.json`` and dataset manifests carry the
task table. Schema-1 directories are converted by :func:`~fabrivla_rl.data.migrate.migrate`.
Names load on first use (TensorDict-backed stores import tensordict only then).
"""

from fabrivla_rl._lazy import lazy_getattr

_LAZY = {
    "DemoDataset": "fabrivla_rl.data.demo_dataset",
    "EpisodeRecord": "fabrivla_rl.data.demo_dataset",
    "PlanItem": "fabrivla_rl.data.plan",
    "RunPlan": "fabrivla_rl.data.plan",
    "EpisodeRow": "fabrivla_rl.data.run_buffer",
    "RunBuffer": "fabrivla_rl.data.run_buffer",
}

__getattr__ = lazy_getattr(__name__, _LAZY)

__all__ = ["DemoDataset", "EpisodeRecord", "EpisodeRow", "PlanItem", "RunBuffer", "RunPlan"]
