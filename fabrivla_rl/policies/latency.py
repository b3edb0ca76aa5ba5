"""The policy side of execution with a latency budget: a chunk is executed from index ``d``.

With ``CollectConfig(latency_steps=d)`` decision k+1 is computed from the observation
rendered ``d`` control steps before prefix k ends, while those steps run
(:mod:`fabrivla_rl.envs.deferred`). The chunk it returns starts at that observation, so its
first ``d`` actions belong to steps that have already elapsed: the executed prefix is
``chunk[d : d + H_e]``. At decision 0 nothing elapsed during the query (the episode had
not started): its prefix is the policy's own, ``chunk[:H_e]``.

:class:`LatencyOffset` sits right after the policy, where the prefix is made, so that a
JCAC module after it is centred on what is executed. JCAC's calibration, however, was
made for the chunk's first H_e entries: its coverage guarantee does not carry over to
``chunk[d : d + H_e]`` for ``d > 0`` (the radii are still computed and recorded, but the
box is not calibrated for that offset).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from fabrivla_rl import keys
from fabrivla_rl.errors import ConfigurationError

_NO_CHUNK = (
    "executes the chunk from index d, but this policy writes no action chunk "
    f"{keys.ACTION_CHUNK_KEY} (the scripted expert + noise has none): use a chunking policy "
    "(a FabriVLA checkpoint) or latency_steps=0"
)


class LatencyOffset(TensorDictModuleBase):
    """Writes ``action`` = ``chunk[d : d + H_e, :a]`` for decisions after the first (``("plan", "decision") > 0``).

    ``a`` is the width of the policy's own ``action``; at decision 0 that ``action`` is kept.
    Needs ``d + H_e <= H`` (the chunk's horizon).

    Examples:
        >>> offset = LatencyOffset(latency_steps=2, n_exec=5)
        >>> td = TensorDict({("vla_action", "chunk"): torch.arange(8.0).reshape(1, 8, 1).expand(2, 8, 1),
        ...                  "action": torch.zeros(2, 5, 1), ("plan", "decision"): torch.tensor([0, 3])}, [2])
        >>> offset(td)["action"][..., 0]
        tensor([[0., 0., 0., 0., 0.],
                [2., 3., 4., 5., 6.]])
    """

    in_keys = [keys.ACTION_CHUNK_KEY, keys.ACTION_KEY, keys.PLAN_DECISION_KEY]
    out_keys = [keys.ACTION_KEY]

    def __init__(self, latency_steps: int, n_exec: int, horizon: int | None = None):
        super().__init__()
        from fabrivla_rl.envs.executor import check_latency

        self.latency_steps, self.n_exec = check_latency(latency_steps, n_exec), int(n_exec)
        if horizon is not None:
            self._check_horizon(int(horizon))

    def _check_horizon(self, horizon: int) -> None:
        d, n = self.latency_steps, self.n_exec
        if d + n > horizon:
            raise ConfigurationError(
                f"latency_steps={d} executes chunk[{d}:{d + n}], past the policy's chunk horizon "
                f"H={horizon}: d + H_e must be <= H (use latency_steps <= {horizon - n} or a "
                "shorter H_e)"
            )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        chunk = tensordict.get(keys.ACTION_CHUNK_KEY, None)
        if chunk is None:
            raise ConfigurationError(f"latency_steps={self.latency_steps} {_NO_CHUNK}")
        decision = tensordict.get(keys.PLAN_DECISION_KEY, None)
        if decision is None:
            raise ConfigurationError(
                f"the latency offset needs the decision index {keys.PLAN_DECISION_KEY} (a plan "
                "env writes it): at decision 0 no step elapsed during the query"
            )
        action = tensordict.get(keys.ACTION_KEY)
        if action.shape[-2] != self.n_exec:
            raise ConfigurationError(
                f"the policy writes prefixes of {action.shape[-2]} actions; the latency offset "
                f"was set up for H_e={self.n_exec}"
            )
        self._check_horizon(chunk.shape[-2])
        d, n = self.latency_steps, self.n_exec
        late = chunk[..., d : d + n, : action.shape[-1]].to(action.dtype)
        first = (decision <= 0).reshape(*decision.shape, 1, 1)
        tensordict.set(keys.ACTION_KEY, torch.where(first, action, late))
        return tensordict


def _chunk_horizon(policy) -> int | None:
    """The chunk horizon H of a FabriVLA policy (or of the first module of a sequence that is one)."""
    config = getattr(policy, "config", None)
    head = getattr(config, "head", None)
    if head is not None:
        return int(head.horizon)
    return None


def _writes_chunk(policy) -> bool:
    return keys.ACTION_CHUNK_KEY in [k if isinstance(k, str) else tuple(k) for k in getattr(policy, "out_keys", [])]


def with_latency(policy, latency_steps: int, n_exec: int):
    """``policy`` with :class:`LatencyOffset` where its prefix is made: before a JCAC module, else appended.

    Refuses a policy that writes no chunk (the scripted expert + noise).
    """
    from fabrivla_rl.policies.jcac import JCACModule

    modules = list(policy.module) if isinstance(policy, TensorDictSequential) else [policy]
    at = next((i for i, m in enumerate(modules) if isinstance(m, JCACModule)), len(modules))
    if not any(_writes_chunk(m) for m in modules[:at]):
        raise ConfigurationError(f"latency_steps={latency_steps} {_NO_CHUNK}")
    horizon = next((h for h in map(_chunk_horizon, modules[:at]) if h is not None), None)
    offset = LatencyOffset(latency_steps, n_exec, horizon)
    return TensorDictSequential(*modules[:at], offset, *modules[at:])


@dataclass(frozen=True)
class LatencyFactory:
    """A picklable factory of ``with_latency(build(), ...)``, for worker processes."""

    build: object
    latency_steps: int
    n_exec: int

    def __call__(self):
        return with_latency(self.build(), self.latency_steps, self.n_exec)


__all__ = ["LatencyFactory", "LatencyOffset", "with_latency"]
