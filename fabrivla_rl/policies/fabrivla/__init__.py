"""FabriVLA: truncated InternVL3.5 backbone, shallow-layer fusion, gated flow-matching head."""

from fabrivla_rl.policies.fabrivla.checkpoint import checkpoint_fingerprint, count_parameters, load_policy, save_policy
from fabrivla_rl.policies.fabrivla.config import FabriVLAConfig, HeadConfig, preset
from fabrivla_rl.policies.fabrivla.model import FabriVLA
from fabrivla_rl.policies.fabrivla.policy import FabriVLAPolicy

__all__ = [
    "FabriVLA",
    "FabriVLAConfig",
    "FabriVLAPolicy",
    "checkpoint_fingerprint",
    "HeadConfig",
    "count_parameters",
    "load_policy",
    "preset",
    "save_policy",
]
