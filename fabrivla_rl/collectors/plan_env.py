"""A decision-level env that runs the items of a run plan, one episode per claimed item.

At every reset the env claims the next unclaimed plan item from a shared board
(:mod:`fabrivla_rl.collectors.claims`), switches to that item's task and condition (its
decision envs are cached) and resets with the item's layout seed. Once the plan is
exhausted it idles (see :mod:`fabrivla_rl.collectors.idle`), so TorchRL collectors, which
run for a frame budget, can keep stepping until the driver has every episode it needs.

Each output carries, besides the decision env's keys (see
:func:`fabrivla_rl.envs.factory.make_decision_env`):

* ``("plan", "item" | "task_index" | "decision")``: which episode and decision this is
  (``task_index`` into the suite's task table);
* ``"plan_error"``: empty, or the error that ended the episode (the env caught it); a
  root key, because TorchRL's shared-memory workers can write text only at the root;
* ``("policy_query", "noise_seed")``: the seed of the next query's sampling noise, a
  function of (episode, decision) only;
* with ``reference_fraction > 0``, ``("reference", "prefix")`` on each step's output: the
  scripted expert's commanded prefix A* from the state this decision started at, found by
  simulator cloning (:mod:`fabrivla_rl.envs.cloning`) at a seeded subset of decisions
  (NaN elsewhere). The policy's episode is unchanged by it, bit for bit;
* with ``drawn_window = K > 0``, a reference also at the episode's drawn decision
  D ~ U{0..K-1} (:func:`~fabrivla_rl.envs.cloning.drawn_decision`), and with
  ``stop_at_drawn`` the episode ends (truncated) right after D: the state at D depends
  only on what came before, so an on-policy calibration episode need not run further.

A step that raises (a simulator instability, a failing transform) ends the episode with
``done`` and ``truncated`` set and the error text; the env that raised is discarded and
rebuilt for the next episode, so the run goes on.

With ``latency_steps > 0`` the decision envs defer the last actions of each prefix
(:mod:`fabrivla_rl.envs.deferred`); every env is joined before it is reset, switched away
from or closed. Expert references need the simulator at the rendered state between steps,
which a deferred tail moves on from, so the two are not combined.
"""

from __future__ import annotations

import os
import traceback
from collections import OrderedDict
from dataclasses import dataclass, field

import torch
from tensordict import NonTensorData, TensorDict, TensorDictBase
from torchrl.data import Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from fabrivla_rl import keys
from fabrivla_rl.collectors.config import REFERENCE_AND_LATENCY
from fabrivla_rl.collectors.idle import IDLE, placeholder
from fabrivla_rl.collectors.plan import PlanItem, decision_noise_seed
from fabrivla_rl.envs import instability
from fabrivla_rl.envs.cloning import cloned, drawn_decision, expert_lookahead, reference_selected
from fabrivla_rl.envs.conditions import condition_transforms
from fabrivla_rl.envs.deferred import join_deferred
from fabrivla_rl.envs.factory import make_decision_env
from fabrivla_rl.envs.rendering import set_render_threads
from fabrivla_rl.envs.suite import get_suite
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.faults import reach

PLAN_KEY, ITEM_KEY, TASK_INDEX_KEY, DECISION_KEY = (
    keys.PLAN_KEY,
    keys.PLAN_ITEM_KEY,
    keys.PLAN_TASK_INDEX_KEY,
    keys.PLAN_DECISION_KEY,
)
ERROR_KEY = keys.PLAN_ERROR_KEY
_SCALAR = torch.Size([])


@dataclass
class _Current:
    item: PlanItem | None = None
    env: EnvBase | None = None
    decision: int = 0
    last: TensorDictBase | None = None  # the last output, for placeholders and error endings
    error: str = ""  # set when the reset itself failed


class PlanEnv(EnvBase):
    """Runs claimed plan items through cached decision envs (one task + condition each).

    Args:
        items: the plan's items (indexable by item id; one suite).
        board: an object with ``claim() -> int | None``.
        n_exec: executed horizon H_e.
        env_kwargs: passed to the suite's env (cameras, image_size, max_episode_steps).
        cache_size: decision envs kept alive per worker (plans are task-major).
        reference_fraction: share of decisions that get an expert reference by cloning (0: none).
        drawn_window, stop_at_drawn: a reference at each episode's drawn decision
            D ~ U{0..drawn_window-1} (0: none), and end the episode right after it.
        variable_length: the executor runs the input's ``prefix_length`` actions of each
            prefix (radius-triggered replanning) instead of all H_e.
        latency_steps, concurrent: the executor's latency budget ``d`` (the last ``d`` actions
            of a prefix run while the next decision is computed; in a thread if ``concurrent``).
        video_dir, video_fps: write each episode's control-rate video there as ``<item>.mp4``
            (:mod:`fabrivla_rl.collectors.video`) at ``video_fps`` frames per second.

    Examples:
        >>> from fabrivla_rl.collectors.claims import FileClaimBoard
        >>> plan = build_plan("mt50", ["reach-v3"], 2)
        >>> board = FileClaimBoard("/tmp/claims"); board.reset([0, 1])
        >>> env = PlanEnv(list(plan), board, n_exec=5, env_kwargs={"image_size": (32, 32)})
        >>> env.reset()["plan", "item"], env.reset()["plan", "item"], env.reset()["plan", "item"]
        (tensor(0), tensor(1), tensor(-1))
    """

    batch_locked = True

    def __init__(
        self,
        items,
        board,
        *,
        n_exec: int,
        env_kwargs: dict | None = None,
        cache_size: int = 2,
        reference_fraction: float = 0.0,
        drawn_window: int = 0,
        stop_at_drawn: bool = False,
        variable_length: bool = False,
        latency_steps: int = 0,
        concurrent: bool = True,
        video_dir: str | None = None,
        video_fps: float = 10.0,
    ):
        super().__init__(device="cpu", batch_size=())
        if not 0 <= reference_fraction <= 1:
            raise ConfigurationError(f"reference_fraction must be in [0, 1], got {reference_fraction}")
        if drawn_window < 0 or (stop_at_drawn and not drawn_window):
            raise ConfigurationError("stop_at_drawn needs a drawn decision window >= 1")
        if latency_steps and (reference_fraction > 0 or drawn_window):
            raise ConfigurationError(REFERENCE_AND_LATENCY)
        self._reference_fraction = float(reference_fraction)
        self._drawn_window, self._stop_at_drawn = int(drawn_window), bool(stop_at_drawn)
        self._references = self._reference_fraction > 0 or self._drawn_window > 0
        self._variable_length = bool(variable_length)
        self._latency = {"latency_steps": int(latency_steps), "concurrent": bool(concurrent)}
        self._experts: dict = {}
        instability.install()  # MuJoCo's instability warnings end episodes (and never reach MUJOCO_LOG.TXT)
        self._items = list(items)
        self._suite = get_suite(self._items[0].suite)
        self._task_index = {task: i for i, task in enumerate(self._suite.tasks)}
        self._board = board
        self._n_exec = n_exec
        self._env_kwargs = dict(env_kwargs or {})
        self._cache_size = cache_size
        self._envs: OrderedDict = OrderedDict()
        self._video = (video_dir, float(video_fps))
        self._recorders: dict = {}  # (task, condition) -> the ControlFrameRecorder of that env
        self._cur = _Current()
        template = self._decision_env(self._items[0].task, "nominal")
        self._make_specs(template)
        self._idle_template = template.reset()  # a real observation, so placeholders stack with real outputs

    # -- specs -----------------------------------------------------------------
    def _make_specs(self, template: EnvBase) -> None:
        obs = template.full_observation_spec.clone()
        obs[PLAN_KEY] = Composite(
            item=Unbounded(shape=(), dtype=torch.int64),
            task_index=Unbounded(shape=(), dtype=torch.int64),
            decision=Unbounded(shape=(), dtype=torch.int64),
        )
        obs[ERROR_KEY] = NonTensor(shape=(), example_data="")
        obs[keys.POLICY_QUERY_KEY] = Composite(noise_seed=Unbounded(shape=(), dtype=torch.int64))
        # the simulator's state beside the one the policy saw (they differ under state noise)
        obs[keys.TRUE_STATE_KEY] = obs[keys.STATE_KEY].clone()
        # the seed is a state of the decision env (an input of its reset); here the plan
        # chooses it, so it is a plain observation (ParallelEnv stacks partial resets
        # from observation keys only)
        for key, spec in template.full_state_spec.items(True, True):
            obs[key] = spec.clone()
        if self._references:
            shape = template.full_action_spec[keys.ACTION_KEY].shape
            obs[keys.REFERENCE_KEY] = Unbounded(shape=shape, dtype=torch.float32)
            self.__dict__["_no_reference"] = torch.full(shape, float("nan"))  # for decisions without one
        self.full_observation_spec = obs
        self.full_action_spec = template.full_action_spec.clone()
        self.full_reward_spec = template.full_reward_spec.clone()
        self.full_done_spec = template.full_done_spec.clone()

    # -- decision envs ---------------------------------------------------------
    def _decision_env(self, task: str, condition: str) -> EnvBase:
        key = (task, condition)
        env = self._envs.pop(key, None)
        if env is None:
            control, decision = condition_transforms(condition)
            if self._video[0] is not None:
                from fabrivla_rl.collectors.video import ControlFrameRecorder

                control = [*control, self._recorders.setdefault(key, ControlFrameRecorder())]
            env = make_decision_env(
                self._suite,
                task,
                n_exec=self._n_exec,
                control_transforms=control,
                decision_transforms=decision,
                variable_length=self._variable_length,
                **self._latency,
                **self._env_kwargs,
            )
        self._envs[key] = env
        while len(self._envs) > self._cache_size:
            old_key, old = self._envs.popitem(last=False)
            self._recorders.pop(old_key, None)
            _close(old)
        return env

    def _write_video(self, item: PlanItem) -> None:
        """The ended episode's control-rate video (``video_dir/<item>.mp4``), when videos are on."""
        recorder = self._recorders.get((item.task, item.condition))
        if recorder is not None and recorder.frames:
            from pathlib import Path

            from fabrivla_rl.collectors.video import write_video

            write_video(recorder.frames, Path(self._video[0]) / f"{item.item:06d}.mp4", self._video[1])
            recorder.frames = []

    def _discard(self, item: PlanItem) -> None:
        env = self._envs.pop((item.task, item.condition), None)
        if env is not None:
            try:
                _close(env)
            except Exception:  # a broken env may fail to close; it is dropped either way
                pass

    def _reference(self) -> torch.Tensor | None:
        """The expert's prefix from the current state (cloned and restored), if this decision gets one."""
        cur = self._cur
        seed = decision_noise_seed(cur.item.noise_seed, cur.decision)
        if not (reference_selected(seed, cur.decision, self._reference_fraction) or self._at_drawn()):
            return None
        task = cur.item.task
        if task not in self._experts:
            self._experts[task] = self._suite.make_expert(task)
        with cloned(cur.env):
            return expert_lookahead(cur.env, self._experts[task], cur.last, self._n_exec)

    def _at_drawn(self) -> bool:
        """Whether the current decision is the episode's drawn one (on-policy calibration)."""
        cur = self._cur
        if not self._drawn_window:
            return False
        return cur.decision == drawn_decision(cur.item.seed, self._task_index[cur.item.task], self._drawn_window)

    # -- outputs ---------------------------------------------------------------
    def _annotate(self, td: TensorDictBase, error: str = "", reference: torch.Tensor | None = None) -> TensorDictBase:
        cur = self._cur
        item = cur.item
        ids = torch.tensor(
            [IDLE, IDLE, cur.decision, 0]
            if item is None
            else [
                item.item,
                self._task_index[item.task],
                cur.decision,
                decision_noise_seed(item.noise_seed, cur.decision),
            ]
        )
        td.set(
            PLAN_KEY,
            TensorDict._new_unsafe({"item": ids[0], "task_index": ids[1], "decision": ids[2]}, batch_size=_SCALAR),
        )
        td.set(ERROR_KEY, NonTensorData(error, batch_size=_SCALAR, device="cpu"))
        td.set(keys.POLICY_QUERY_KEY, TensorDict._new_unsafe({"noise_seed": ids[3]}, batch_size=_SCALAR))
        if td.get(keys.TRUE_STATE_KEY, None) is None:  # nothing perturbed the state
            td.set(keys.TRUE_STATE_KEY, td.get(keys.STATE_KEY))
        if self._references:
            td.set(keys.REFERENCE_KEY, self.__dict__["_no_reference"].clone() if reference is None else reference)
        return td

    def _placeholder(self, done: bool) -> TensorDictBase:
        return placeholder(self._idle_template if self._cur.last is None else self._cur.last, done)

    # -- env API ---------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        """Seeds come from the plan; the collector's seed has nothing to set."""

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if self._cur.env is not None:
            join_deferred(self._cur.env)  # before any transform of its reset can reach the simulator
        claimed = self._board.claim()
        if claimed is None:
            self._cur = _Current(last=self._cur.last)
            out = self._placeholder(done=False)
            del out["reward"]
            return self._annotate(out)
        item = self._items[claimed]
        self._cur = _Current(item=item)
        try:
            self._cur.env = self._decision_env(item.task, item.condition)
            instability.discard()
            out = self._cur.env.reset(TensorDict({keys.EPISODE_SEED_KEY: item.seed}))
            instability.raise_if_unstable()
        except Exception as err:  # a reset that fails ends the episode at its first step
            self._cur.env = None
            self._cur.error = _describe(err)
            out = self._placeholder(done=False)
            del out["reward"]
            return self._annotate(out)
        self._cur.last = out  # placeholders clone it and annotate their copy
        return self._annotate(out)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cur = self._cur
        if cur.item is None:
            return self._annotate(self._placeholder(done=True))
        error, reference = cur.error, None
        if not error:
            try:
                if self._references:
                    reference = self._reference()
                stop = self._stop_at_drawn and self._at_drawn()
                out = cur.env._step(tensordict)
                reach("worker-episode")
                instability.raise_if_unstable()  # MuJoCo reset a diverged state: the episode fails to run
                if stop:  # the drawn decision is recorded; nothing after it is needed
                    for key in ("done", "truncated"):
                        if key in out.keys():
                            out.set(key, torch.ones_like(out.get(key)))
            except Exception as err:
                error = _describe(err)
        if error:
            self._write_video(cur.item)  # what ran before the error
            self._discard(cur.item)
            self._recorders.pop((cur.item.task, cur.item.condition), None)
            cur.decision += 1
            return self._annotate(self._placeholder(done=True), error)
        cur.last = out
        cur.decision += 1
        if self._recorders and bool(out.get("done").any()):
            self._write_video(cur.item)
        return self._annotate(out, reference=reference)

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in self._envs.values():
            _close(env)
        self._envs.clear()
        super().close(raise_if_closed=raise_if_closed)


def _close(env: EnvBase) -> None:
    join_deferred(env)  # TransformedEnv.close closes the base env before the executor
    env.close()


def _describe(err: BaseException) -> str:
    frame = traceback.extract_tb(err.__traceback__)[-1] if err.__traceback__ else None
    where = f" ({frame.filename.rsplit('/', 1)[-1]}:{frame.lineno})" if frame else ""
    return f"{type(err).__name__}: {err}{where}"


@dataclass
class PlanEnvFactory:
    """Picklable constructor of :class:`PlanEnv`, for spawned and remote workers.

    ``render_threads``: software-render threads for the envs it builds in *other*
    processes (Ray workers, which Ray starts without our environment variables); envs it
    builds in the process that made it (a collector's spec env) leave that process's
    renderer alone.
    """

    items: list
    board: object
    n_exec: int
    env_kwargs: dict = field(default_factory=dict)
    render_threads: int | None = None
    creator_pid: int = field(default_factory=os.getpid)
    reference_fraction: float = 0.0
    drawn_window: int = 0
    stop_at_drawn: bool = False
    variable_length: bool = False
    latency_steps: int = 0
    concurrent: bool = True
    video_dir: str | None = None
    video_fps: float = 10.0

    def __call__(self) -> PlanEnv:
        import fabrivla_rl  # noqa: F401  (GL backend before mujoco, in fresh workers)

        if self.render_threads and os.getpid() != self.creator_pid:
            set_render_threads(self.render_threads)
        return PlanEnv(
            self.items,
            self.board,
            n_exec=self.n_exec,
            env_kwargs=self.env_kwargs,
            reference_fraction=self.reference_fraction,
            drawn_window=self.drawn_window,
            stop_at_drawn=self.stop_at_drawn,
            variable_length=self.variable_length,
            latency_steps=self.latency_steps,
            concurrent=self.concurrent,
            video_dir=self.video_dir,
            video_fps=self.video_fps,
        )
