"""Policies: scripted experts now; FabriVLA and JCAC modules build on the same keys."""

from fabrivla_rl.policies.experts import ScriptedExpert

__all__ = ["ScriptedExpert"]
