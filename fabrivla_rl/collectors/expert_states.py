"""Expert-state decisions at scale, rendering one frame per episode.

JCAC is fit, calibrated and tested on decisions made at states the scripted expert visits,
with the expert's next H_e executed actions as the reference prefix. Building them from
demonstration datasets renders a frame every few steps of every episode; here each
episode of a split is run twice without cameras and renders exactly one frame:

1. the suite's expert runs the episode (layout from ``(task, seed)``) with no rendering;
2. the decision step is drawn from the episode id among the steps with at least H_e
   actions after them (:func:`~fabrivla_rl.policies.jcac.decisions.decision_step`);
3. a deterministic replay of the expert's raw actions returns the simulator to that step,
   rendering only there. The frame and state are the ones a normal rendered run has at that
   step, bit for bit (``tests/collectors/test_expert_states.py``), and the replayed state is
   checked against the first pass.

The frozen policy is queried in fixed chunks of episodes (one batched call per chunk), so
the decisions do not depend on the number of workers. Each chunk is committed atomically
with a digest; a resumed build skips the committed chunks that verify. On disk::

    <dir>/build.json                     what is built (refused on resume if it differs)
    <dir>/chunks/<task>/<first:05d>/     decision-table rows of one chunk (TensorDict memmap)
    <dir>/decisions.json, <dir>/table/   the joined table, read by :func:`load_decisions`
"""

from __future__ import annotations

import atexit
import json
import multiprocessing as mp
import pickle
import shutil
import time
import zlib
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from fabrivla_rl import keys
from fabrivla_rl.data.atomic import commit_directory, quarantine_corrupt, remove_partial_writes, settings_changes
from fabrivla_rl.data.decision_table import decision_rows
from fabrivla_rl.envs.rendering import DEFAULT_PRESET
from fabrivla_rl.errors import ConfigurationError, DataError, EnvError
from fabrivla_rl.faults import reach
from fabrivla_rl.threads import budget, set_torch_threads

BUILD_VERSION = 1


@dataclass(frozen=True)
class ExpertStateBuild:
    """Which expert-state decisions to build: ``episodes`` per task of ``split``, one decision each.

    ``cameras``, ``image_size`` and ``render_preset`` must be the frames the policy was trained
    on; ``chunk`` episodes share one batched policy call (fixed, so results do not depend on
    the worker count).

    Examples:
        >>> build = ExpertStateBuild("mt50", ("reach-v3",), "calibration", episodes=20, n_exec=5)
        >>> [c for c in build.chunks()]
        [('reach-v3', 0, 10), ('reach-v3', 10, 20)]
    """

    suite: str
    tasks: tuple[str, ...]
    split: str
    episodes: int
    n_exec: int
    cameras: tuple[str, ...] = ("corner2",)
    image_size: int = 112
    render_preset: str = DEFAULT_PRESET
    max_episode_steps: int | None = None  # default: the suite's horizon
    first_episode: int = 0
    chunk: int = 10
    thumbnail_size: int = 32
    condition: str = "nominal"  # decision-level perturbations only (what the policy sees at a static state)

    def __post_init__(self):
        if self.episodes < 1 or self.chunk < 1 or self.n_exec < 1:
            raise ConfigurationError("episodes, chunk and n_exec must be >= 1")
        from fabrivla_rl.envs.conditions import condition_transforms

        control, _ = condition_transforms(self.condition)
        if control:
            raise ConfigurationError(
                f"'{self.condition}' perturbs the dynamics (control steps), not a static state: "
                "expert-state decisions can only carry decision-level perturbations"
            )

    def chunks(self) -> list[tuple[str, int, int]]:
        """``(task, first, stop)`` episode-index ranges, task by task."""
        last = self.first_episode + self.episodes
        return [
            (t, a, min(a + self.chunk, last)) for t in self.tasks for a in range(self.first_episode, last, self.chunk)
        ]

    def identity(self) -> dict:
        d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}
        if d["condition"] == "nominal":  # builds of clean states name no condition
            del d["condition"]
        return {"version": BUILD_VERSION, **d}


# -- one episode ---------------------------------------------------------------------
_CACHE: dict = {}  # one env and expert per task and settings, per process
_PERCEPTION: dict = {}  # condition -> its decision-level transforms, built once per process


@atexit.register
def _close_cached_envs() -> None:
    """Free the GL contexts while the interpreter can still do so (else OSMesa errors at exit)."""
    for env, _ in _CACHE.values():
        env.close(raise_if_closed=False)
    _CACHE.clear()


def _env_and_expert(build: ExpertStateBuild, task: str):
    from fabrivla_rl.envs.factory import make_control_env
    from fabrivla_rl.envs.suite import get_suite

    key = (build.suite, task, build.cameras, build.image_size, build.render_preset, build.max_episode_steps)
    if key not in _CACHE:
        suite = get_suite(build.suite)
        kwargs = {
            "cameras": build.cameras,
            "image_size": (build.image_size,) * 2,
            "render_preset": build.render_preset,
            "max_episode_steps": build.max_episode_steps or suite.embodiment.horizon,
        }
        _CACHE[key] = (make_control_env(suite, task, **kwargs), suite.make_expert(task))
    return _CACHE[key]


def _perceived(build: ExpertStateBuild, td):
    """``td`` as the policy sees it under the build's (decision-level) condition."""
    from fabrivla_rl.envs.conditions import condition_transforms

    if build.condition not in _PERCEPTION:
        _PERCEPTION[build.condition] = condition_transforms(build.condition)[1]
    if not _PERCEPTION[build.condition]:
        return td
    td = td.clone()
    for transform in _PERCEPTION[build.condition]:  # each seeds itself from the episode, as at a reset
        td = transform._reset(td, td)
    return td


def _reset(env, seed: int, render: bool, build: ExpertStateBuild | None = None):
    """Reset to layout ``seed``, in the scene the build's condition asks for (``lighting@night``, a mix)."""
    from fabrivla_rl.envs.conditions import SceneSetting

    if build is not None:
        if build.condition not in _PERCEPTION:
            from fabrivla_rl.envs.conditions import condition_transforms

            _PERCEPTION[build.condition] = condition_transforms(build.condition)[1]
        for transform in _PERCEPTION[build.condition]:
            if isinstance(transform, SceneSetting):
                transform.request(getattr(env, "base_env", env), seed)
    from fabrivla_rl.envs import instability

    instability.install()
    instability.discard()
    out = env.reset(TensorDict({keys.EPISODE_SEED_KEY: seed, keys.RENDER_REQUEST_KEY: render}))
    instability.raise_if_unstable()
    return out


def _step(env, action: torch.Tensor, render: bool):
    from fabrivla_rl.envs.instability import raise_if_unstable

    out = env.step(TensorDict({keys.ACTION_KEY: action, keys.RENDER_REQUEST_KEY: render}))["next"]
    raise_if_unstable()  # a diverged simulation reset itself: this episode's states are void
    return out


def expert_state(build: ExpertStateBuild, task: str, seed: int) -> TensorDict | None:
    """The expert's state at the drawn decision step of episode ``(task, seed)``, with its frame.

    Returns the env's observation there (``observation``, ``privileged``), the reference
    prefix (``reference``: the next H_e executed actions), ``step`` and the episode's
    ``length`` and ``success``; ``None`` if the episode is shorter than H_e.
    """
    from fabrivla_rl.policies.jcac.decisions import decision_step

    env, expert = _env_and_expert(build, task)
    td = _reset(env, seed, render=False, build=build)
    raw, executed, states = [], [], []
    while True:  # 1. the expert's episode, no frames
        states.append(td.get(keys.STATE_KEY))
        action = torch.from_numpy(np.asarray(expert.act(td.get(keys.PRIVILEGED_OBS_KEY).numpy()), dtype=np.float32))
        td = _step(env, action, render=False)
        reach("worker-episode")
        raw.append(action)
        executed.append(td.get(keys.EXECUTED_ACTION_KEY))
        if td.get("done").item():
            break
    length, success = len(raw), bool(td.get(keys.SUCCESS_KEY).item())
    if length < build.n_exec:
        return None
    t = decision_step(task, seed, torch.arange(length - build.n_exec + 1))  # 2. the decision step
    td = _reset(env, seed, render=t == 0, build=build)  # 3. replay to it, rendering there only
    for k in range(t):
        td = _step(env, raw[k], render=k == t - 1)
    if not torch.equal(td.get(keys.STATE_KEY), states[t]):
        raise EnvError(f"{task}/{seed}: replaying the expert's actions did not reach the same state at step {t}")
    td = _perceived(build, td)
    return TensorDict(
        {
            keys.OBSERVATION_KEY: td.get(keys.OBSERVATION_KEY).clone(),
            keys.PRIVILEGED_OBS_KEY: td.get(keys.PRIVILEGED_OBS_KEY).clone(),
            "reference": torch.stack(executed[t : t + build.n_exec]),
            "step": torch.tensor(t),
            "length": torch.tensor(length),
            "success": torch.tensor(success),
        }
    )


# -- one chunk -------------------------------------------------------------------------
def chunk_rows(policy, build: ExpertStateBuild, task: str, first: int, stop: int) -> TensorDict | None:
    """Decision-table rows of episodes ``first..stop-1`` of ``task``: one batched policy query."""
    from fabrivla_rl.envs.suite import get_suite

    suite = get_suite(build.suite)
    split = suite.layouts.split(build.split)
    states, seeds = [], []
    for episode in range(first, stop):
        seed = split.seed(episode)
        state = expert_state(build, task, seed)
        if state is not None:
            states.append(state)
            seeds.append(seed)
    if not states:
        return None
    n = len(states)
    batch = torch.stack(states)
    task_index = torch.full((n,), suite.tasks.index(task))
    query = TensorDict(
        {
            keys.OBSERVATION_KEY: batch.get(keys.OBSERVATION_KEY),
            keys.PRIVILEGED_OBS_KEY: batch.get(keys.PRIVILEGED_OBS_KEY),
            keys.PLAN_TASK_INDEX_KEY: task_index,
            keys.NOISE_SEED_KEY: torch.tensor([zlib.crc32(f"{task}/{s}/query".encode()) for s in seeds]),
        },
        batch_size=[n],
    )
    query[keys.INSTRUCTION_KEY] = [suite.instructions[task]] * n
    out = policy(query)
    return decision_rows(
        prefix=out.get(keys.ACTION_KEY),
        task_index=task_index,
        seed=torch.tensor(seeds),
        step=batch["step"],
        observed_state=batch.get(keys.STATE_KEY),
        true_state=batch.get(keys.TRUE_STATE_KEY, None),
        reference=batch["reference"],
        context=out.get(keys.POLICY_CONTEXT_KEY),
        state=out.get(keys.POLICY_STATE_KEY),
        prefix_success=batch["success"],  # here: whether the expert's episode succeeded
        images=batch.get(keys.IMAGE_KEY) if build.thumbnail_size else None,
        thumbnail_size=build.thumbnail_size,
    )


def _chunk_dir(root: Path, task: str, first: int) -> Path:
    return root / "chunks" / task / f"{first:05d}"


def _commit_chunk(policy, build: ExpertStateBuild, root: Path, task: str, first: int, stop: int) -> int:
    rows = chunk_rows(policy, build, task, first, stop)
    rows = rows if rows is not None else decision_rows(prefix=torch.zeros(0, build.n_exec, 1))
    commit_directory(_chunk_dir(root, task, first), lambda tmp: rows.memmap(tmp / "table"))
    return len(rows)


# -- worker processes -------------------------------------------------------------------
_WORKER: dict = {}


@dataclass(frozen=True)
class _Given:
    """A factory returning a policy that pickles as it is (the scripted expert)."""

    module: object

    def __call__(self):
        return self.module


def _init_worker(factory, threads: int) -> None:
    import fabrivla_rl  # noqa: F401  (the GL backend before mujoco)
    from fabrivla_rl.collectors.orphans import exit_with_parent

    exit_with_parent()

    set_torch_threads(threads)
    _WORKER["policy"] = factory()


def _run_chunk(build: ExpertStateBuild, root: str, task: str, first: int, stop: int) -> int:
    return _commit_chunk(_WORKER["policy"], build, Path(root), task, first, stop)


# Worker pools stay up between builds of the same policy: a spawned worker imports the
# simulators and loads the policy (about 20 s on a 2-core CPU), and a JCAC study builds four
# or five splits one after another.
_POOLS: dict[tuple, ProcessPoolExecutor] = {}


def _pool(factory, fingerprint: str, workers: int, threads: int) -> tuple[tuple, ProcessPoolExecutor]:
    key = (fingerprint, workers, threads, zlib.crc32(pickle.dumps(factory)))
    if key not in _POOLS:
        _POOLS[key] = ProcessPoolExecutor(
            workers, mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=(factory, threads)
        )
    return key, _POOLS[key]


@atexit.register
def close_worker_pools() -> None:
    """Shut down the worker pools kept between builds (also at exit)."""
    while _POOLS:
        _POOLS.popitem()[1].shutdown(wait=True, cancel_futures=True)


# -- the build ---------------------------------------------------------------------------
def build_expert_state_decisions(
    loaded,
    build: ExpertStateBuild,
    out,
    *,
    workers: int = 2,
    meta: dict | None = None,
    progress: bool = True,
    say=print,
) -> TensorDict:
    """Build (or resume) ``build``'s decisions of the policy ``loaded`` into ``out``; return the table.

    ``loaded``: a :class:`~fabrivla_rl.policies.loading.LoadedPolicy` (its ``factory``
    rebuilds the policy in each worker). ``meta`` is written into ``decisions.json``.
    """
    from fabrivla_rl.data.writer_lock import exclusive_writer

    with exclusive_writer(out):  # one writer per decision build
        return _build(loaded, build, Path(out), workers, meta, progress, say)


def _build(loaded, build: ExpertStateBuild, root: Path, workers: int, meta, progress: bool, say) -> TensorDict:
    from fabrivla_rl.policies.jcac.decisions import save_decisions

    identity = {**build.identity(), "policy_fingerprint": loaded.fingerprint}
    record = root / "build.json"
    if record.exists():
        old = json.loads(record.read_text())
        if old != identity:
            raise DataError(f"{root} holds another build ({settings_changes(old, identity)}); use another directory")
    else:
        record.write_text(json.dumps(identity, indent=2))
    if (root / "chunks").exists():  # chunks a killed build left half-written
        remove_partial_writes(root / "chunks", "*/.tmp-*")
    chunks = build.chunks()
    dirs = [_chunk_dir(root, t, a) for t, a, _ in chunks]
    corrupt = quarantine_corrupt([d for d in dirs if d.exists()])
    if corrupt:
        say(f"{len(corrupt)} committed chunk(s) changed after their commit and will be rebuilt")
    todo = [c for c, d in zip(chunks, dirs) if not d.exists()]
    total = build.episodes * len(build.tasks)
    done_episodes = total - sum(stop - first for _, first, stop in todo)
    bar = tqdm(
        total=total,
        initial=done_episodes,
        desc=f"expert-state decisions ({build.split})",
        unit="ep",
        disable=not progress,
    )
    t0 = time.perf_counter()
    if todo and workers <= 1:
        for task, first, stop in todo:
            _commit_chunk(loaded.module, build, root, task, first, stop)
            bar.update(stop - first)
    elif todo:
        factory = loaded.factory or _Given(loaded.module)
        threads = budget("policy-in-workers", env_workers=workers).worker_threads
        key, pool = _pool(factory, loaded.fingerprint, workers, threads)
        try:
            pending = {pool.submit(_run_chunk, build, str(root), *c): c for c in todo}
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    _, first, stop = pending.pop(f)
                    f.result()  # re-raise a worker's error here
                    bar.update(stop - first)
        except BaseException:  # an error or an interrupt: no half-used pool survives the build
            _POOLS.pop(key, None)
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    bar.close()
    parts = [TensorDict.load_memmap(d / "table") for d in dirs]
    table = torch.cat([p.to_tensordict() for p in parts if len(p)])
    shutil.rmtree(root / "table", ignore_errors=True)  # the joined table of an earlier, complete build
    save_decisions(
        table,
        root,
        {
            "split": build.split,
            "n_exec": build.n_exec,
            "suite": build.suite,
            "tasks": list(_suite_tasks(build.suite)),
            "policy_fingerprint": loaded.fingerprint,
            "build": identity,
            **(meta or {}),
        },
    )
    if todo:
        say(
            f"{build.split}: {len(table)} decisions from {total} episodes in {time.perf_counter() - t0:.0f} s "
            f"({workers} worker(s))"
        )
    return table


def _suite_tasks(suite: str) -> tuple[str, ...]:
    from fabrivla_rl.envs.suite import get_suite

    return get_suite(suite).tasks


__all__ = ["ExpertStateBuild", "build_expert_state_decisions", "chunk_rows", "expert_state"]
