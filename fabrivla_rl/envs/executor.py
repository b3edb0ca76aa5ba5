"""Decision-level execution: one outer step runs the executed prefix of a chunk.

The policy writes ``action`` as an ``(H_e, d)`` prefix; :class:`ChunkExecutor` runs it
as ``H_e`` control steps of the env beneath it (stopping early when the episode ends),
so transforms placed *between* the base env and the executor act at every control step,
and transforms placed after it act once per decision::

    TransformedEnv(base, Compose(*control_step_transforms, ChunkExecutor(5), *decision_transforms))

Only the last control step of a prefix renders (plus reset and the step that ends an
episode), so one decision costs one render.

Two paths, one result:

* **lean**: nothing sits between the base env and the executor, and the base env
  implements :class:`ControlStepEnv`; the executor drives it without building a
  TensorDict per intermediate control step;
* **general**: anything else; every control step goes through the env's ``_step`` and
  the control-step transforms beneath the executor.

Both read the clipped action the simulator applied from ``executed_action``; an env that
does not write it gets :class:`RecordExecutedAction` beneath the executor
(:func:`fabrivla_rl.envs.make_decision_env` adds it), and the executor refuses, at
construction, an env that has neither.

With a latency budget (``latency_steps=d > 0``, lean path only) the last ``d`` actions of
each prefix are deferred to the next step, or run in a thread while the policy is queried
(:mod:`fabrivla_rl.envs.deferred`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, TensorSpec, Unbounded
from torchrl.envs import Compose, EnvBase, Transform, TransformedEnv

from fabrivla_rl import keys
from fabrivla_rl.envs.deferred import DeferredTail
from fabrivla_rl.errors import ConfigurationError, EnvError

_RENDER, _NO_RENDER = torch.tensor(True), torch.tensor(False)
_MISSING_EXECUTED = (
    f"the chunk executor needs '{keys.EXECUTED_ACTION_KEY}' from the env beneath it; this env does not write "
    "it: put RecordExecutedAction() beneath the executor (make_decision_env does)"
)


def _executed(td: TensorDictBase) -> torch.Tensor:
    executed = td.get(keys.EXECUTED_ACTION_KEY, None)
    if executed is None:
        raise ConfigurationError(_MISSING_EXECUTED)
    return executed


_SCALAR = torch.Size([])
_NOT_LEAN = (
    "a latency budget (latency_steps > 0) runs the deferred tail on the base env's control_step: it needs "
    "the lean path (a ControlStepEnv base env that writes executed_action, with no control-step transforms "
    "beneath the executor)"
)


def check_latency(latency_steps: int, n_exec: int, *, variable_length: bool = False) -> int:
    """``latency_steps`` if it is a budget the executor can keep: ``0 <= d < H_e``, fixed-length prefixes."""
    try:
        d = int(latency_steps)
    except (TypeError, ValueError):
        d = -1
    if d != latency_steps or d < 0 or (d and d >= int(n_exec)):
        raise ConfigurationError(
            f"the latency budget must be an integer in 0..H_e-1 = 0..{int(n_exec) - 1} control "
            f"steps (the head of a prefix keeps at least one), got {latency_steps}"
        )
    if d and variable_length:
        raise ConfigurationError(
            "a latency budget (latency_steps > 0) runs fixed-length prefixes; it cannot be "
            "combined with variable-length prefixes (radius-triggered replanning)"
        )
    return d


class ControlStepEnv(Protocol):
    """The lean control-step protocol a base env may implement for the chunk executor.

    * ``control_step(action) -> (done, success)``: apply one action without building a
      TensorDict;
    * ``last_executed_action``: the clipped action (numpy, ``(d,)``) the last call applied;
    * ``control_output(render) -> TensorDict``: the output of the last control step
      (``_step`` must equal ``control_step`` followed by ``control_output``);
    * ``_step`` with ``replay_last_step`` in its input returns the last transition again
      without stepping (the executor's way out when the episode ended inside a prefix).
    """

    def control_step(self, action) -> tuple[bool, bool]: ...

    @property
    def last_executed_action(self) -> np.ndarray: ...

    def control_output(self, render: bool) -> TensorDictBase: ...


@dataclass(slots=True)
class EpisodeCounters:
    """Per-episode counters of a suite env, kept off the env object (``EnvBase.__setattr__`` is slow)."""

    seed: int = -1
    t: int = 0
    done: bool = True
    last: tuple | None = None  # what the last control step produced, for control_output


def checked_action(task: str, action, action_dim: int, episode: EpisodeCounters) -> np.ndarray:
    """The action one control step applies: float64, clipped to [-1, 1].

    Refused with an :class:`EnvError` instead of reaching the simulator: a step after the
    episode ended, a wrong shape, a non-finite entry (a simulator would take NaN silently).
    """
    if episode.done:
        raise EnvError(f"{task}: step after the episode ended; reset first")
    if isinstance(action, torch.Tensor):
        action = action.detach().cpu().numpy()
    action = np.asarray(action, dtype=np.float64)
    if action.shape != (action_dim,):
        raise EnvError(f"{task}: expected an action of shape ({action_dim},), got {action.shape}")
    if not np.isfinite(action).all():
        raise EnvError(f"{task}: non-finite action {action.tolist()} at step {episode.t}")
    return np.clip(action, -1.0, 1.0)


def set_suite_specs(
    env: EnvBase,
    *,
    state_dim: int,
    action_dim: int,
    privileged_dim: int,
    image_size: tuple[int, int],
    action_spec: TensorSpec | None = None,
    reward_spec: TensorSpec | None = None,
) -> None:
    """The specs every suite env declares: the canonical observation (state, one frame per camera
    of ``env.cameras``, the privileged observation, instruction, step count, success, the executed
    action), the episode seed as a state, the action in [-1, 1] (or ``action_spec``), done flags."""
    observation = Composite(state=Unbounded(shape=(state_dim,), dtype=torch.float32))
    if env.cameras:
        h, w = image_size
        observation["image"] = Composite({c: Bounded(0, 255, shape=(3, h, w), dtype=torch.uint8) for c in env.cameras})
    env.observation_spec = Composite(
        {
            keys.OBSERVATION_KEY: observation,
            keys.PRIVILEGED_KEY: Composite(observation=Unbounded(shape=(privileged_dim,), dtype=torch.float64)),
            keys.INSTRUCTION_KEY: NonTensor(shape=(), example_data=env.instruction),
            keys.STEP_COUNT_KEY: Bounded(0, env.max_episode_steps, shape=(), dtype=torch.int64),
            keys.SUCCESS_KEY: Categorical(2, shape=(1,), dtype=torch.bool),
            keys.EXECUTED_ACTION_KEY: Bounded(-1.0, 1.0, shape=(action_dim,), dtype=torch.float32),
        }
    )
    # the seed is a state (an input of reset as well as an output): TransformedEnv
    # forwards to the base env's reset only the state keys of its input
    env.full_state_spec = Composite({keys.EPISODE_SEED_KEY: Unbounded(shape=(), dtype=torch.int64)})
    env.action_spec = action_spec or Bounded(-1.0, 1.0, shape=(action_dim,), dtype=torch.float32)
    env.reward_spec = reward_spec or Bounded(0.0, 1.0, shape=(1,), dtype=torch.float32)
    env.full_done_spec = Composite(
        done=Categorical(2, shape=(1,), dtype=torch.bool),
        terminated=Categorical(2, shape=(1,), dtype=torch.bool),
        truncated=Categorical(2, shape=(1,), dtype=torch.bool),
    )


class LeanStepping:
    """``_step`` for a base env that implements :class:`ControlStepEnv`: one control step, then its output.

    Put it before ``EnvBase`` (or a TorchRL wrapper) in the bases; the env needs a ``task``
    attribute (named in errors). ``replay_last_step`` returns the last step's output rendered.
    """

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.get(keys.REPLAY_LAST_STEP_KEY, None) is not None:
            return self.control_output(render=True)
        action = tensordict.get(keys.ACTION_KEY, None)
        if action is None:
            raise EnvError(f"{self.task}: the step input has no '{keys.ACTION_KEY}' entry")
        self.control_step(action)
        return self.control_output(render=bool(tensordict.get(keys.RENDER_REQUEST_KEY, True)))


def implements_control_step(env) -> bool:
    """Whether ``env``'s class implements :class:`ControlStepEnv` (checked on the class, so no
    property is evaluated)."""
    return all(hasattr(type(env), name) for name in ("control_step", "last_executed_action", "control_output"))


class RecordExecutedAction(Transform):
    """Writes ``executed_action``: the action clipped to the action spec's bounds.

    The adapter for envs that do not report what they applied; it sits beneath the chunk
    executor (a control-step transform). For an unbounded action spec the action is
    recorded as given.

    Examples:
        >>> env = TransformedEnv(base, Compose(RecordExecutedAction(), ChunkExecutor(5)))
    """

    def __init__(self):
        super().__init__(in_keys=[], out_keys=[keys.EXECUTED_ACTION_KEY])

    def _bounds(self):
        spec = self.parent.full_action_spec[keys.ACTION_KEY]
        low, high = getattr(spec.space, "low", None), getattr(spec.space, "high", None)
        return low, high

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        spec = self.parent.full_action_spec[keys.ACTION_KEY]
        observation_spec[keys.EXECUTED_ACTION_KEY] = spec.clone().to(torch.float32)
        return observation_spec

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # innermost transform: its inverse sees the action the base env will apply, after
        # every control-step perturbation above it (_step only sees the commanded one)
        self.__dict__["_applied"] = tensordict.get(keys.ACTION_KEY, None)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        action = self.__dict__.get("_applied")
        action = tensordict.get(keys.ACTION_KEY) if action is None else action
        low, high = self._bounds()
        if low is not None:
            action = torch.minimum(torch.maximum(action, low.to(action)), high.to(action))
        next_tensordict.set(keys.EXECUTED_ACTION_KEY, action.to(torch.float32))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape = self.parent.full_action_spec[keys.ACTION_KEY].shape
        tensordict_reset.set(keys.EXECUTED_ACTION_KEY, torch.zeros(shape))
        return tensordict_reset

    # simulator cloning (fabrivla_rl.envs.cloning)
    def snapshot_state(self):
        return self.__dict__.get("_applied")

    def restore_state(self, state) -> None:
        self.__dict__["_applied"] = state


class ChunkExecutor(Transform):
    """Runs an ``(H_e, d)`` action prefix as ``H_e`` control steps of an unbatched env.

    The outer transition keeps the prefix under ``action`` and adds
    ``("executor", "executed_steps")`` (control steps actually run),
    ``("executor", "success")`` (success flag raised at any of them) and
    ``("executor", "executed_actions")`` (the clipped actions the simulator applied,
    zero after the episode ended).

    With ``variable_length=True`` the action spec gains ``prefix_length`` (1..H_e): the
    policy side says how many of the prefix's actions to run this decision (radius-triggered
    replanning); the rest are not executed (zeros in ``executed_actions``).

    It replaces :class:`torchrl.envs.MultiAction` here: it steps the parent env through
    its private ``_step`` (no per-step spec processing, no ``step_mdp`` copies), or,
    with no control-step transforms, through the base env's :class:`ControlStepEnv`;
    ``benchmarks/bench_env.py`` measures both against the raw simulator and MultiAction.

    With ``latency_steps=d`` (``0 <= d < H_e``; lean path only, not with ``variable_length``)
    a step first runs the pending tail of the previous prefix (its last ``d`` actions;
    an episode that ends there ends the step, and the new prefix does not run), then the
    first ``H_e - d`` actions of the new one, renders, and keeps the last ``d`` pending.
    The report (``executed_actions``, ``executed_steps``, ``success``) is what the step
    applied: tail, then head. ``concurrent=True`` runs the pending tail in a thread from
    the moment the step returns; ``False`` runs it at the start of the next step; both
    give the same episode (:mod:`fabrivla_rl.envs.deferred`). ``d = 0`` is the synchronous
    executor, unchanged. Decision transforms after the executor must read only the step's
    output, not the simulator (the thread may be stepping it).

    Examples:
        >>> from fabrivla_rl.envs import get_suite
        >>> base = get_suite("mt50").make_env("reach-v3", image_size=(64, 64))
        >>> env = TransformedEnv(base, ChunkExecutor(5))
        >>> td = env.reset()
        >>> td["action"] = torch.zeros(5, 4)
        >>> env.step(td)["next", "executor", "executed_steps"]
        tensor(5)
        >>> late = TransformedEnv(get_suite("mt50").make_env("reach-v3"), ChunkExecutor(5, latency_steps=2))
        >>> td = late.reset(); td["action"] = torch.zeros(5, 4)
        >>> late.step(td)["next", "executor", "executed_steps"]  # the head; 2 actions run during the next query
        tensor(3)
    """

    def __init__(
        self, n_exec: int = 5, *, variable_length: bool = False, latency_steps: int = 0, concurrent: bool = True
    ):
        if int(n_exec) < 1:
            raise ConfigurationError(f"the executed horizon H_e must be >= 1, got {n_exec}")
        check_latency(latency_steps, n_exec, variable_length=variable_length)
        super().__init__(in_keys=[], out_keys=[])
        self.n_exec = int(n_exec)
        self.variable_length = bool(variable_length)
        self.latency_steps = int(latency_steps)
        self.concurrent = bool(concurrent)
        # plain holders: nn.Module.__setattr__ is too slow for per-decision state
        self._decision: dict = {}
        self._lean_cache: dict = {}
        self._pending: list = [None]  # the deferred tail (latency_steps > 0), in a holder for the same reason

    # -- specs -----------------------------------------------------------------
    def transform_input_spec(self, input_spec: TensorSpec) -> TensorSpec:
        if input_spec.shape != torch.Size([]):
            raise ConfigurationError("ChunkExecutor wraps an unbatched env; batch it afterwards (ParallelEnv)")
        action_spec = input_spec["full_action_spec"]
        leaf = action_spec[keys.ACTION_KEY]
        action_spec[keys.ACTION_KEY] = leaf.unsqueeze(0).expand(self.n_exec, *leaf.shape)
        if self.variable_length:
            action_spec[keys.PREFIX_LENGTH_KEY] = Bounded(1, self.n_exec, shape=(), dtype=torch.int64)
        return input_spec

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if keys.EXECUTED_ACTION_KEY not in observation_spec.keys():
            raise ConfigurationError(_MISSING_EXECUTED)
        d = self.parent.full_action_spec[keys.ACTION_KEY].shape[-1]
        observation_spec[keys.EXECUTOR_KEY] = Composite(
            executed_steps=Bounded(0, self.n_exec, shape=(), dtype=torch.int64),
            success=Categorical(2, shape=(1,), dtype=torch.bool),
            executed_actions=Bounded(-1.0, 1.0, shape=(self.n_exec, d), dtype=torch.float32),
        )
        return observation_spec

    # -- hooks -----------------------------------------------------------------
    def _lean_base(self) -> EnvBase | None:
        """The base env, when nothing sits between it and us and it is a :class:`ControlStepEnv`."""
        parent = self.parent
        cached = self._lean_cache.get(id(parent))
        if cached is None:
            cached = self._lean_cache[id(parent)] = (parent, self._find_lean_base(parent))
        return cached[1]

    @staticmethod
    def _find_lean_base(parent) -> EnvBase | None:
        if (
            isinstance(parent, TransformedEnv)
            and isinstance(parent.transform, Compose)
            and not len(parent.transform)
            and implements_control_step(parent.base_env)
        ):
            return parent.base_env
        return None

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        prefix = tensordict.get(keys.ACTION_KEY, None)
        if prefix is None:
            raise EnvError(f"the executor expects an ({self.n_exec}, d) prefix under '{keys.ACTION_KEY}'")
        if prefix.ndim != 2 or prefix.shape[0] != self.n_exec:
            raise EnvError(f"the executor runs prefixes of shape ({self.n_exec}, d); got {tuple(prefix.shape)}")
        if self.latency_steps:
            return self._inv_call_deferred(tensordict, prefix)
        length = self._length(tensordict)
        decision = self._decision = {
            "prefix": prefix,
            "executed": [],
            "success": False,
            "done": False,
            "length": length,
        }
        lean = self._lean_base() if length > 1 else None
        decision["lean"] = lean is not None
        if lean is None:
            # control-step transforms sit beneath us: the env's own step runs action 0,
            # _step runs the rest through the parent so that those transforms see each one
            tensordict.set(keys.ACTION_KEY, prefix[0])
            tensordict.set(keys.RENDER_REQUEST_KEY, _RENDER if length == 1 else _NO_RENDER)
            return tensordict
        # lean path: run all but the last action here; the env's own step runs the last
        # one and builds (and renders) the only TensorDict of this decision
        rows = prefix.detach().cpu().numpy()
        if _run_lean_steps(lean, rows[: length - 1], decision, tensordict):
            return tensordict
        tensordict.set(keys.ACTION_KEY, prefix[length - 1])
        tensordict.set(keys.RENDER_REQUEST_KEY, _RENDER)
        return tensordict

    def _inv_call_deferred(self, tensordict: TensorDictBase, prefix: torch.Tensor) -> TensorDictBase:
        """Latency ``d``: the previous prefix's pending tail, then the head of this one (lean path)."""
        lean = self._lean_base()
        if lean is None:
            raise ConfigurationError(_NOT_LEAN)
        decision = self._decision = {
            "prefix": prefix,
            "executed": [],
            "success": False,
            "done": False,
            "length": self.n_exec,
            "lean": True,
            "base": lean,
        }
        tail, self._pending[0] = self._pending[0], None
        if tail is not None:
            executed, done, success = tail.result()
            decision["executed"] += executed
            decision["success"] = success
            if done:  # the episode ended inside the tail: this prefix does not run
                decision["done"] = True
                tensordict.set(keys.REPLAY_LAST_STEP_KEY, _RENDER)
                return tensordict
        rows = prefix.detach().cpu().numpy()
        head = self.n_exec - self.latency_steps
        if _run_lean_steps(lean, rows[: head - 1], decision, tensordict):
            return tensordict
        decision["tail"] = rows[head:].copy()  # its own copy: the prefix buffer may be reused by the next query
        tensordict.set(keys.ACTION_KEY, prefix[head - 1])
        tensordict.set(keys.RENDER_REQUEST_KEY, _RENDER)
        return tensordict

    def _length(self, tensordict: TensorDictBase) -> int:
        """How many actions of the prefix run this decision: H_e, or the input's ``prefix_length``."""
        if not self.variable_length:
            return self.n_exec
        length = tensordict.get(keys.PREFIX_LENGTH_KEY, None)
        if length is None:
            raise EnvError(
                f"this executor runs variable-length prefixes: the input needs '{keys.PREFIX_LENGTH_KEY}' "
                f"(1..{self.n_exec})"
            )
        return min(max(int(length), 1), self.n_exec)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        decision, self._decision = self._decision, {}
        prefix, executed = decision["prefix"], decision["executed"]
        success = decision["success"]
        if not decision["done"]:  # the env's own step ran an action: account for it
            executed.append(_executed(next_tensordict))
            success |= next_tensordict.get(keys.SUCCESS_KEY).item()
        done = next_tensordict.get("done").item()
        if not decision["lean"]:
            step, length = self._control_step, decision["length"]
            while len(executed) < length and not done:
                n = len(executed)
                # the intermediate transition is ours alone: feed it back as the next input
                next_tensordict.set(keys.ACTION_KEY, prefix[n])
                next_tensordict.set(keys.RENDER_REQUEST_KEY, _RENDER if n == length - 1 else _NO_RENDER)
                next_tensordict = step(next_tensordict)
                executed.append(_executed(next_tensordict))
                success |= next_tensordict.get(keys.SUCCESS_KEY).item()
                done = next_tensordict.get("done").item()
        n = len(executed)
        executed = torch.stack(executed).to(torch.float32)
        if n < self.n_exec:
            executed = torch.cat([executed, executed.new_zeros(self.n_exec - n, executed.shape[-1])])
        if not done and "tail" in decision:  # latency: the tail runs from now (concurrent) or next step
            self._pending[0] = DeferredTail(decision["base"], decision["tail"], self.concurrent)
        return self._write_report(next_tensordict, n, success, executed)

    def _beneath(self) -> tuple[EnvBase, list[Transform]]:
        """The base env and the transforms beneath this executor, as they are.

        TorchRL's ``self.parent`` rebuilds the env beneath from *clones* of those
        transforms, which would give stateful control-step transforms (an action delay) a
        second, separate state for the intermediate steps of every prefix.
        """
        cached = self._lean_cache.get("beneath")
        if cached is None:
            container = self.__dict__["_container"]()
            if isinstance(container, Compose):
                transforms = list(container.transforms)
                cached = (container.__dict__["_container"]().base_env, transforms[: transforms.index(self)])
            else:
                cached = (container.base_env, [])
            self._lean_cache["beneath"] = cached
        return cached

    def _control_step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """One control step through the transforms beneath (as ``TransformedEnv._step`` does)."""
        base, beneath = self._beneath()
        applied = tensordict.clone(False)
        for transform in reversed(beneath):
            applied = transform._inv_call(applied)
        next_tensordict = base._step(applied)
        for transform in beneath:
            next_tensordict = transform._step(tensordict, next_tensordict)
        return next_tensordict

    @staticmethod
    def _write_report(td: TensorDictBase, n: int, success: bool, executed: torch.Tensor) -> TensorDictBase:
        report = {
            keys.EXECUTED_STEPS_KEY[1]: torch.tensor(n),
            keys.PREFIX_SUCCESS_KEY[1]: torch.tensor([success]),
            "executed_actions": executed,
        }
        td.set(keys.EXECUTOR_KEY, TensorDict._new_unsafe(report, batch_size=_SCALAR))
        return td

    # -- the deferred tail (latency_steps > 0) ----------------------------------
    def join_deferred(self) -> None:
        """Wait for a tail running in its thread: afterwards nothing touches the simulator."""
        tail = self._pending[0]
        if tail is not None:
            tail.join()

    def _discard_pending(self) -> None:
        tail, self._pending[0] = self._pending[0], None
        if tail is not None:
            tail.join()  # its outcome and error go with it: the base env is reset or closed next

    def _reset_env_preprocess(self, tensordict):
        self._discard_pending()  # before the base env resets (our _reset runs after it)
        return super()._reset_env_preprocess(tensordict)

    def close(self) -> None:
        self._discard_pending()
        super().close()

    # simulator cloning (fabrivla_rl.envs.cloning): between decisions nothing is in flight
    # but a deferred tail, joined (cloned() joins it before any snapshot) and kept
    def snapshot_state(self):
        tail = self._pending[0]
        return dict(self._decision), None if tail is None else tail.snapshot()

    def restore_state(self, state) -> None:
        decision, tail = state
        self._decision = dict(decision)
        self._pending[0] = None if tail is None else tail.snapshot()

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._decision = {}
        self._pending[0] = None
        d = _executed(tensordict_reset).shape[-1]
        return self._write_report(tensordict_reset, 0, False, torch.zeros(self.n_exec, d))


def _run_lean_steps(lean, rows, decision: dict, tensordict: TensorDictBase) -> bool:
    """Run ``rows`` through the lean protocol, recording each executed action; True if the episode ended."""
    for row in rows:
        done, success = lean.control_step(row)
        decision["executed"].append(torch.from_numpy(lean.last_executed_action))
        decision["success"] |= success
        if done:
            decision["done"] = True
            tensordict.set(keys.REPLAY_LAST_STEP_KEY, _RENDER)
            return True
    return False
