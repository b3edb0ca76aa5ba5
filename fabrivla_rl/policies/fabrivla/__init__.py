"""FabriVLA: truncated InternVL3.5 backbone, shallow-layer fusion, gated flow-matching head.

Names load on first use: the model itself needs torch and transformers only; the TensorDict
policy wrapper (``FabriVLAPolicy``) imports tensordict when it is asked for.
"""

from fabrivla_rl._lazy import lazy_getattr

_LAZY = {
    "checkpoint_fingerprint": "fabrivla_rl.policies.fabrivla.checkpoint",
    "count_parameters": "fabrivla_rl.policies.fabrivla.checkpoint",
    "load_policy": "fabrivla_rl.policies.fabrivla.checkpoint",
    "save_policy": "fabrivla_rl.policies.fabrivla.checkpoint",
    "FabriVLAConfig": "fabrivla_rl.policies.fabrivla.config",
    "HeadConfig": "fabrivla_rl.policies.fabrivla.config",
    "preset": "fabrivla_rl.policies.fabrivla.config",
    "FabriVLA": "fabrivla_rl.policies.fabrivla.model",
    "FabriVLAPolicy": "fabrivla_rl.policies.fabrivla.policy",
}

__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = list(_LAZY)
