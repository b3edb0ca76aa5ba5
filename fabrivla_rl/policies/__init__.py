"""Policies: FabriVLA, JCAC, and the noisy-expert stand-in; each suite's scripted expert lives in its suite.

Names load on first use, so the model code (``policies.fabrivla.model``, ``policies.jcac.heads``)
imports with torch and transformers alone (the GPU check script relies on it).
"""

_LAZY = {"NoisyExpertPolicy": "fabrivla_rl.policies.noisy_expert"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["NoisyExpertPolicy"]
