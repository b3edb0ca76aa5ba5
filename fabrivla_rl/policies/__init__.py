"""Policies: FabriVLA, JCAC, the noisy-expert stand-in and seeded random prefixes; each suite's scripted expert lives in its suite.

Names load on first use, so the model code (``policies.fabrivla.model``, ``policies.jcac.heads``)
imports with torch and transformers alone (the GPU check script relies on it).
"""

from fabrivla_rl._lazy import lazy_getattr

_LAZY = {
    "NoisyExpertPolicy": "fabrivla_rl.policies.noisy_expert",
    "RandomChunkPolicy": "fabrivla_rl.policies.random_chunks",
}

__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = ["NoisyExpertPolicy", "RandomChunkPolicy"]
