"""Expert demonstration collection: parallel, resumable, episode-atomic.

Each work item is one ``(task, layout)`` episode of a split of one suite. Workers run the
suite's scripted expert on its env, render every ``image_stride``-th observation, and
commit the episode to a :class:`~fabrivla_rl.data.DemoDataset` themselves. Re-running
the same command skips every episode already committed (after verifying it).
"""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from fabrivla_rl import keys
from fabrivla_rl.collectors.demo_config import DemoConfig, scene_for
from fabrivla_rl.collectors.summary import summarize, write_summary
from fabrivla_rl.data.demo_dataset import DemoDataset, EpisodeRecord
from fabrivla_rl.envs.factory import make_control_env
from fabrivla_rl.envs.rendering import render_threads_per_worker
from fabrivla_rl.envs.suite import get_suite
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.faults import reach

# -- one episode (runs in a worker) ---------------------------------------------
_ENVS: dict[tuple, object] = {}  # per-process cache: building a task costs ~0.5 s
_EXPERTS: dict[tuple, object] = {}


def _env_for(task: str, settings: dict):
    preset = settings["render_preset"]
    key = (
        settings["suite"],
        task,
        tuple(settings["cameras"]),
        settings["image_size"],
        settings["max_episode_steps"],
        preset,
    )
    if key not in _ENVS:
        _ENVS[key] = make_control_env(
            settings["suite"],
            task,
            cameras=tuple(settings["cameras"]),
            image_size=(settings["image_size"],) * 2,
            max_episode_steps=settings["max_episode_steps"],
            render_preset=preset,
        )
    return _ENVS[key]


def run_expert_episode(task: str, seed: int, settings: dict) -> tuple[TensorDict, TensorDict]:
    """Roll the scripted expert out once; return ``(steps, frames)`` (see DemoDataset)."""
    env = _env_for(task, settings)
    suite = get_suite(settings["suite"])
    expert = _EXPERTS.get((settings["suite"], task))
    if expert is None:
        expert = _EXPERTS[settings["suite"], task] = suite.make_expert(task)
    stride = settings["image_stride"]
    scene = scene_for(settings, seed)
    if scene:
        env.request_scene(**scene)
    from fabrivla_rl.envs import instability

    instability.install()
    instability.discard()
    td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))
    instability.raise_if_unstable()
    steps, frames = [], [td.get(keys.IMAGE_KEY, None)]
    while True:
        raw = torch.from_numpy(np.asarray(expert.act(td.get(keys.PRIVILEGED_OBS_KEY).numpy()), dtype=np.float32))
        t = len(steps)
        request = torch.tensor((t + 1) % stride == 0)
        out = env.step(TensorDict({keys.ACTION_KEY: raw, keys.RENDER_REQUEST_KEY: request}))["next"]
        reach("worker-episode")
        instability.raise_if_unstable()  # a diverged simulation is a failed episode, never a demonstration
        steps.append(
            {
                "observation": {"state": td.get(keys.STATE_KEY)},
                "privileged": {"observation": td.get(keys.PRIVILEGED_OBS_KEY)},
                "raw_action": raw,
                "action": out.get(keys.EXECUTED_ACTION_KEY),
                "reward": out.get("reward"),
                "success": out.get(keys.SUCCESS_KEY),
                "terminated": out.get("terminated"),
                "truncated": out.get("truncated"),
                "step": torch.tensor(t),
            }
        )
        if out.get("done").item():
            break
        if (t + 1) % stride == 0:
            frames.append(out.get(keys.IMAGE_KEY, None))
        td = out
    steps_td = torch.stack([TensorDict(s) for s in steps])
    length = len(steps)
    t_idx = torch.arange(length)
    steps_td["seed"] = torch.full((length,), seed)
    steps_td["episode"] = torch.full((length,), seed - suite.layouts.split(settings["split"]).start)
    steps_td["task_index"] = torch.full((length,), suite.tasks.index(task))
    steps_td["frame_index"] = t_idx // stride
    steps_td["has_frame"] = t_idx % stride == 0
    frame_steps = torch.arange(0, length, stride)
    frames_td = TensorDict({"step": frame_steps}, batch_size=[len(frame_steps)])
    if frames[0] is not None:
        frames_td["image"] = torch.stack(frames[: len(frame_steps)])
    return steps_td, frames_td


def collect_one(root: str, task: str, seed: int, settings: dict) -> EpisodeRecord:
    """Collect and commit one episode; a crash is committed as a discarded record."""
    dataset = DemoDataset(root)
    try:
        steps, frames = run_expert_episode(task, seed, settings)
    except ConfigurationError:  # bad settings fail the whole run, not one episode
        raise
    except Exception as err:  # a simulator failure must not stop the run
        _ENVS.pop(next((k for k in _ENVS if k[1] == task), None), None)
        record = EpisodeRecord(task, seed, settings["split"], False, 0, None, False, f"{type(err).__name__}: {err}")
        dataset.write_episode(record, None, None)
        return record
    success = steps["success"].squeeze(-1)
    first = int(success.nonzero()[0, 0]) if success.any() else None
    ok = first is not None
    record = EpisodeRecord(task, seed, settings["split"], ok, len(steps), first, ok or settings["keep_failed"])
    dataset.write_episode(record, steps, frames)
    return record


# -- the run ----------------------------------------------------------------------
def collect_demos(config: DemoConfig, out: str | Path, *, progress: bool = True) -> list[dict]:
    """Collect what ``config`` asks for into ``out`` (resuming), and write the summary table."""
    from fabrivla_rl.data.writer_lock import exclusive_writer

    with exclusive_writer(out):  # one writer per dataset
        return _collect_demos(config, out, progress)


def _collect_demos(config: DemoConfig, out: str | Path, progress: bool) -> list[dict]:
    dataset = DemoDataset(out)
    settings = config.settings()
    suite = get_suite(config.suite)
    dataset.init(settings, config.suite, list(suite.tasks))
    corrupt = dataset.verify()
    if corrupt:
        print(
            f"{len(corrupt)} committed episode(s) changed after their commit and will be rerun: "
            f"{', '.join(sorted(corrupt))}"
        )
    todo = [(t, s) for t in config.tasks for s in config.seeds() if not dataset.is_done(t, s)]
    total = len(config.tasks) * config.episodes
    bar = tqdm(total=total, initial=total - len(todo), desc="expert demos", unit="ep", disable=not progress)
    successes = 0
    t0 = time.perf_counter()

    def advance(record: EpisodeRecord) -> None:
        nonlocal successes
        successes += record.success
        done = bar.n + 1 - (total - len(todo))
        bar.set_postfix(success=f"{successes}/{done}", ep_per_s=f"{done / (time.perf_counter() - t0):.2f}")
        bar.update()

    try:
        if config.workers <= 1:
            for task, seed in todo:
                advance(collect_one(str(out), task, seed, settings))
        else:
            from fabrivla_rl.collectors.orphans import exit_with_parent

            ctx = multiprocessing.get_context("spawn")
            with (
                render_threads_per_worker(config.workers),
                ProcessPoolExecutor(config.workers, mp_context=ctx, initializer=exit_with_parent) as pool,
            ):
                futures = [pool.submit(collect_one, str(out), t, s, settings) for t, s in todo]
                try:
                    for future in as_completed(futures):
                        advance(future.result())
                except BaseException:
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
    finally:
        bar.close()
    rows = summarize(dataset.records(), config.tasks, config.seeds(), suite)
    write_summary(rows, Path(out), f"Scripted-expert demonstrations ({config.split} split)", suite)
    return rows


__all__ = ["DemoConfig", "collect_demos", "collect_one", "run_expert_episode", "scene_for"]
