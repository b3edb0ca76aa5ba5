"""Policies: FabriVLA, JCAC, and the noisy-expert stand-in; each suite's scripted expert lives in its suite."""

from fabrivla_rl.policies.noisy_expert import NoisyExpertPolicy

__all__ = ["NoisyExpertPolicy"]
