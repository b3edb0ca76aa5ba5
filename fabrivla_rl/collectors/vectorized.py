"""The vectorized backend: one batched simulator object, one plan item per sub-env slot.

A simulator such as ManiSkill's GPU simulation steps ``N`` sub-envs in one call, in one
process; it does not fit "one plan env per worker". :class:`VectorPlanEnv` is one TorchRL
env of batch size ``(N,)`` over such a simulator (a suite's ``vector_env``): slot ``i``
claims plan items at its (partial) resets exactly as a :class:`~fabrivla_rl.collectors.plan_env.PlanEnv`
does in its process, runs each decision's ``(H_e, d)`` prefix as ``H_e`` batched control
steps, and writes the same keys (plan ids, noise seeds, the executor's report), so the
assembler, the buffers, JCAC and the studies see rows they cannot tell apart from the
other backends'. Slots whose episode ends inside a prefix stop counting (the simulator
steps every sub-env; their later steps are ignored), and the control step that ended an
episode is the one that sub-env's row reports. Once the plan is exhausted a slot idles
(:mod:`fabrivla_rl.collectors.idle`).

One simulator runs one task, so the driver runs a plan task by task, one collector each.
The per-decision run conditions, expert references, replanning and latency budgets act on
one simulator per env and are refused here (:func:`check_vectorized`).

Examples:
    >>> plan = build_plan("maniskill", ["PickCube-v1"], 64)
    >>> collect(plan, "runs/ms", policy, CollectConfig(workers=64, layout="vectorized"))   # a CUDA machine
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import torch
from tensordict import NonTensorData, NonTensorStack, TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from fabrivla_rl import keys
from fabrivla_rl.collectors.idle import IDLE
from fabrivla_rl.collectors.plan import decision_noise_seed
from fabrivla_rl.collectors.plan_env import _describe
from fabrivla_rl.envs.conditions import condition_transforms
from fabrivla_rl.envs.suite import get_suite
from fabrivla_rl.errors import ConfigurationError

PLAN_KEY, ERROR_KEY = keys.PLAN_KEY, keys.PLAN_ERROR_KEY


class VectorControlEnv(Protocol):
    """What a suite's batched env (``Suite.vector_env``) implements for this backend.

    A TorchRL env of batch size ``(num_envs,)`` with the canonical keys, plus:

    * ``reset_slots(slots, seeds)``: reset those sub-envs to those layouts, the others untouched;
    * ``control_step(actions (N, d)) -> (done (N,), success (N,))``: one control step of every sub-env;
    * ``last_executed_action``: ``(N, d)``, the clipped actions that step applied;
    * ``control_output(render) -> TensorDict (N,)``: the output of the last control step.
    """

    num_envs: int
    instruction: str

    def reset_slots(self, slots: Sequence[int], seeds: Sequence[int]) -> None: ...

    def control_step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...

    @property
    def last_executed_action(self) -> torch.Tensor: ...

    def control_output(self, render: bool) -> TensorDictBase: ...


def check_vectorized(plan, config) -> None:
    """A clear error unless ``plan`` and ``config`` can run on the vectorized backend."""
    suite = get_suite(plan.suite)
    if suite.vector_env is None:
        raise ConfigurationError(
            f"suite {suite.name} has no batched simulator; the vectorized layout needs one "
            "(use the batched or per-env layout)"
        )
    if config.backend == "ray":
        raise ConfigurationError(
            "the vectorized layout runs one batched simulator in this process; it cannot be "
            "combined with the Ray backend"
        )
    refused = [
        name
        for name, on in (
            (
                "expert references (reference_fraction > 0 or a drawn decision window)",
                config.reference_fraction > 0 or config.drawn_window > 0,
            ),
            ("replanning", config.replans),
            ("a latency budget (latency_steps > 0)", config.latency_steps > 0),
        )
        if on
    ]
    if refused:
        raise ConfigurationError(
            f"the vectorized layout steps every sub-env together and cannot run {refused[0]}; "
            "use the batched or per-env layout"
        )
    acting = sorted({it.condition for it in plan if any(condition_transforms(it.condition))})
    if acting:
        raise ConfigurationError(
            f"the vectorized layout runs conditions that add no transform (nominal); "
            f"{', '.join(acting)} act on one env at a time: use the batched or per-env "
            "layout"
        )


class VectorPlanEnv(EnvBase):
    """Runs claimed plan items of one task in the ``slots`` sub-envs of one batched simulator.

    Args:
        items: the plan's items (indexable by item id; one suite).
        board: an object with ``claim() -> int | None`` (shared by all slots).
        task: the task every claimed item must have (one simulator runs one task).
        n_exec: executed horizon H_e.
        slots: sub-envs of the simulator (the env's batch size).
        env_kwargs: passed to the suite's ``vector_env`` (cameras, image_size, max_episode_steps, ...).

    Examples:
        >>> env = VectorPlanEnv(list(plan), board, task="PickCube-v1", n_exec=5, slots=8)
        >>> td = env.reset(); td["plan", "item"].shape
        torch.Size([8])
    """

    batch_locked = True

    def __init__(self, items, board, *, task: str, n_exec: int, slots: int, env_kwargs: dict | None = None):
        if int(slots) < 1:
            raise ConfigurationError(f"the vectorized layout needs >= 1 sub-env slot, got {slots}")
        super().__init__(device="cpu", batch_size=(int(slots),))
        self._items = list(items)
        self._suite = get_suite(self._items[0].suite)
        self._task, self._task_index = self._suite.check_task(task), self._suite.task_index(task)
        self._board, self._n_exec, self._slots = board, int(n_exec), int(slots)
        self._env_kwargs = dict(env_kwargs or {})
        self._venv = self._open()
        if self._venv.num_envs != self._slots:
            raise ConfigurationError(f"the batched env runs {self._venv.num_envs} sub-envs, not {self._slots}")
        n = self._slots
        self._item = torch.full((n,), IDLE, dtype=torch.int64)
        self._decision = torch.zeros(n, dtype=torch.int64)
        self._errors = [""] * n  # a reset that failed: the slot's episode ends at its first step
        self._last: TensorDictBase | None = None  # the last output (reward included), for steps where nothing runs
        self._instruction = NonTensorStack(
            *(NonTensorData(self._suite.instructions[self._task], device="cpu") for _ in range(n))
        )
        self._make_specs()

    def _open(self):
        return self._suite.make_vector_env(self._task, self._slots, **self._env_kwargs)

    # -- specs -----------------------------------------------------------------
    def _make_specs(self) -> None:
        n, venv = self._slots, self._venv
        obs = venv.full_observation_spec.clone()
        d = venv.full_action_spec[keys.ACTION_KEY].shape[-1]
        scalar = Unbounded(shape=(n,), dtype=torch.int64)
        obs[PLAN_KEY] = Composite(item=scalar.clone(), task_index=scalar.clone(), decision=scalar.clone(), shape=(n,))
        obs[ERROR_KEY] = NonTensor(shape=(n,), example_data="")
        obs[keys.POLICY_QUERY_KEY] = Composite(noise_seed=scalar.clone(), shape=(n,))
        obs[keys.TRUE_STATE_KEY] = obs[keys.STATE_KEY].clone()
        for key, spec in venv.full_state_spec.items(True, True):  # the plan chooses the seed: an observation here
            obs[key] = spec.clone()
        obs[keys.EXECUTOR_KEY] = Composite(
            executed_steps=Bounded(0, self._n_exec, shape=(n,), dtype=torch.int64),
            success=Categorical(2, shape=(n, 1), dtype=torch.bool),
            executed_actions=Bounded(-1.0, 1.0, shape=(n, self._n_exec, d), dtype=torch.float32),
            shape=(n,),
        )
        self.full_observation_spec = obs
        self.full_action_spec = Composite(
            {keys.ACTION_KEY: Bounded(-1.0, 1.0, shape=(n, self._n_exec, d), dtype=torch.float32)}, shape=(n,)
        )
        self.full_reward_spec = venv.full_reward_spec.clone()
        self.full_done_spec = venv.full_done_spec.clone()

    # -- outputs ---------------------------------------------------------------
    def _annotate(self, td: TensorDictBase, errors: list[str]) -> TensorDictBase:
        idle = self._item == IDLE
        noise = [
            0 if item == IDLE else decision_noise_seed(self._items[item].noise_seed, decision)
            for item, decision in zip(self._item.tolist(), self._decision.tolist())
        ]
        task_index = torch.where(idle, IDLE, self._task_index)
        td.set(
            PLAN_KEY,
            TensorDict(
                {"item": self._item.clone(), "task_index": task_index, "decision": self._decision.clone()},
                batch_size=(self._slots,),
            ),
        )
        td.set(ERROR_KEY, NonTensorStack(*(NonTensorData(e, device="cpu") for e in errors)))
        td.set(keys.POLICY_QUERY_KEY, TensorDict({"noise_seed": torch.tensor(noise)}, batch_size=(self._slots,)))
        td.set(keys.TRUE_STATE_KEY, td.get(keys.STATE_KEY).clone())
        td.set(keys.INSTRUCTION_KEY, self._instruction)
        return td

    def _report(self, td: TensorDictBase, steps: torch.Tensor, success: torch.Tensor, executed: torch.Tensor):
        td.set(
            keys.EXECUTOR_KEY,
            TensorDict(
                {"executed_steps": steps, "success": success[:, None], "executed_actions": executed},
                batch_size=(self._slots,),
            ),
        )
        return td

    def _blank_report(self, td: TensorDictBase) -> TensorDictBase:
        d = self.full_action_spec[keys.ACTION_KEY].shape[-1]
        n = self._slots
        return self._report(
            td, torch.zeros(n, dtype=torch.int64), torch.zeros(n, dtype=torch.bool), torch.zeros(n, self._n_exec, d)
        )

    def _output(self, render: bool) -> TensorDictBase:
        return self._venv.control_output(render=render).exclude(keys.INSTRUCTION_KEY)

    # -- env API ---------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        """Seeds come from the plan; the collector's seed has nothing to set."""

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        slots = range(self._slots) if mask is None else mask.reshape(self._slots).nonzero().flatten().tolist()
        starting, seeds = [], []
        for slot in slots:
            claimed = self._board.claim()
            self._item[slot] = IDLE if claimed is None else claimed
            self._decision[slot] = 0
            self._errors[slot] = ""
            if claimed is not None:
                starting.append(slot)
                seeds.append(self._items[claimed].seed)
        if self._venv is None:  # dropped after a failed step
            self._venv = self._open()
        try:
            if starting:
                self._venv.reset_slots(starting, seeds)
        except Exception as err:  # these episodes end at their first step, with the error
            for slot in starting:
                self._errors[slot] = _describe(err)
        out = self._blank_report(self._output(render=True))
        for key in (
            "done",
            "terminated",
            "truncated",
        ):  # every slot starts a decision (the collector reset the done ones)
            out.set(key, torch.zeros_like(out.get(key)))
        self._last = out.clone()
        del out["reward"]
        return self._annotate(out, list(self._errors))

    def _reset_proc_data(self, tensordict, tensordict_reset):
        # _reset returns every slot's current row, reset or not, so the input is replaced whole
        # instead of merged under the "_reset" mask (TorchRL's masked merge cannot merge text entries)
        if tensordict is not None:
            tensordict.pop("_reset", None)
        return super()._reset_proc_data(tensordict, tensordict_reset)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        prefix = tensordict.get(keys.ACTION_KEY).detach().to("cpu", torch.float32)  # a GPU policy's, too
        n, h = self._slots, self._n_exec
        errors = list(self._errors)
        active = (self._item != IDLE) & torch.tensor([not e for e in errors])
        ended = torch.zeros(n, dtype=torch.bool)
        steps = torch.zeros(n, dtype=torch.int64)
        success = torch.zeros(n, dtype=torch.bool)
        executed = torch.zeros(n, h, prefix.shape[-1])
        final = None
        if bool(active.any()):
            prefix = torch.where(active[:, None, None], prefix, torch.zeros_like(prefix))  # idle slots hold still
            try:
                for t in range(h):
                    done, ok = self._venv.control_step(prefix[:, t])
                    running = active & ~ended
                    executed[running, t] = self._venv.last_executed_action[running].float()
                    steps += running
                    success |= running & ok
                    newly = running & done
                    if bool(newly.any()) or t == h - 1:
                        out = self._output(render=True)  # the step that ends an episode renders, as on every backend
                        take = newly if t < h - 1 else running
                        if final is None:
                            final = out
                        else:
                            final[take] = out[take]
                    ended |= newly
            except Exception as err:  # the batched simulator's state is unknown now: every running episode ends
                text = _describe(err)
                errors = [text if bool(a) else e for a, e in zip(active, errors)]
                self._close_venv()
                final = None
        failed = torch.tensor([bool(e) for e in errors]) & (self._item != IDLE)
        if final is None:  # nothing ran (every slot idle, or the simulator failed): the last output
            final = self._last.clone()
        for key in ("done", "truncated"):  # idle slots and failed episodes end now (the idle protocol)
            final.set(key, final.get(key) | (~active | failed)[:, None])
        final.set("terminated", final.get("terminated") & ~failed[:, None])
        final.set("reward", torch.where((active & ~failed)[:, None], final.get("reward"), 0.0))
        self._report(final, torch.where(failed, 0, steps), success & ~failed, executed * (~failed)[:, None, None])
        self._decision += (self._item != IDLE).long()
        self._errors = [""] * n
        self._last = final.clone()
        return self._annotate(final, errors)

    def _close_venv(self) -> None:
        venv, self._venv = self._venv, None
        try:
            venv.close()
        except Exception:  # a broken simulator may fail to close; it is dropped either way
            pass

    def close(self, *, raise_if_closed: bool = True) -> None:
        if self._venv is not None:
            self._close_venv()
        super().close(raise_if_closed=raise_if_closed)


@dataclass
class VectorPlanEnvFactory:
    """Picklable constructor of :class:`VectorPlanEnv` (the collector builds its env from it)."""

    items: list
    board: object
    task: str
    n_exec: int
    slots: int
    env_kwargs: dict = field(default_factory=dict)

    def __call__(self) -> VectorPlanEnv:
        return VectorPlanEnv(
            self.items, self.board, task=self.task, n_exec=self.n_exec, slots=self.slots, env_kwargs=self.env_kwargs
        )
