"""DAgger labels by simulator cloning: the states a policy visits, each with the expert's chunk from there.

One episode of a task and layout seed runs the policy in closed loop on its decision env.
At every decision the simulator and every transform are snapshot, the suite's scripted
expert acts for H control steps from there (:func:`~fabrivla_rl.envs.cloning.expert_lookahead`),
and everything is restored (:func:`~fabrivla_rl.envs.cloning.cloned`): the policy's episode
goes on unchanged, and the decision's frames and state get the expert's H-step chunk as a
training target. Steps after the look-ahead ended the episode are padded with the last
action held (``action_is_pad``), as demonstration chunks are.

An episode's labels are committed atomically as one directory (a digest is checked before
a resume skips it)::

    <dir>/<task>/<seed:06d>/labels.safetensors   frames (n, V, 3, h, w) uint8, state, actions (n, H, d), pad
    <dir>/<task>/<seed:06d>/episode.json         success, control steps, decisions, policy fingerprint

:func:`load_labels` reads a directory back as :class:`~fabrivla_rl.policies.fabrivla.data.ChunkSamples`.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from fabrivla_rl import keys
from fabrivla_rl.data.atomic import commit_directory, quarantine_corrupt, remove_partial_writes
from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.threads import budget, set_torch_threads

LABELS, EPISODE = "labels.safetensors", "episode.json"


@dataclass(frozen=True)
class LabelJob:
    """Which episodes to run and label: ``episodes`` per task of ``split`` with the policy ``policy``.

    ``label=False`` runs the same closed-loop episodes without look-aheads (an evaluation).

    Examples:
        >>> job = LabelJob("runs/policy/checkpoint", "libero-safety", ("can_to_plate",), "train", episodes=10)
        >>> label_episodes(job, "runs/dagger/round_1/labels")
    """

    policy: str
    suite: str
    tasks: tuple[str, ...]
    split: str
    episodes: int
    first_episode: int = 0
    image_size: int = 112
    max_episode_steps: int | None = None
    label: bool = True
    noise_salt: int = 0  # decorrelates the policy noise of different rounds on the same seeds
    workers: int = 2
    scene_mix: tuple[tuple[str, tuple[str, ...]], ...] = ()  # (setting, values): seed s runs values[s % n]

    def __post_init__(self):
        if self.episodes < 1 or self.workers < 0:
            raise ConfigurationError("episodes must be >= 1 and workers >= 0", settings=("episodes", "workers"))

    def seeds(self) -> list[int]:
        from fabrivla_rl.envs.suite import get_suite

        split = get_suite(self.suite).layouts.split(self.split)
        return [split.seed(i) for i in range(self.first_episode, self.first_episode + self.episodes)]


def decision_noise_seed(seed: int, decision: int, salt: int) -> int:
    """The policy's noise seed at a decision (a pure function of the episode, decision and round)."""
    return (int(seed) * 1_000_003 + int(decision) * 7919 + int(salt) * 104_729) & 0x7FFF_FFFF


_WORKER: dict = {}  # per process: the loaded policy and one decision env per task


def _policy_and_env(job: LabelJob, task: str):
    from fabrivla_rl.envs.factory import make_decision_env
    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.policies.loading import load_collection_policy

    if _WORKER.get("policy_spec") != job.policy:
        _WORKER.clear()
        _WORKER["policy_spec"] = job.policy
        _WORKER["policy"] = load_collection_policy(job.policy, suite=job.suite)
    loaded = _WORKER["policy"]
    key = ("env", task)
    if key not in _WORKER:
        suite = get_suite(job.suite)
        env_kwargs = {
            "cameras": loaded.cameras,
            "image_size": (job.image_size,) * 2,
            "max_episode_steps": job.max_episode_steps or suite.embodiment.horizon,
        }
        if loaded.render_preset is not None:
            env_kwargs["render_preset"] = loaded.render_preset
        _WORKER[key] = (make_decision_env(suite, task, n_exec=loaded.n_exec, **env_kwargs), suite.make_expert(task))
    return loaded, *_WORKER[key]


def run_episode(job: LabelJob, task: str, seed: int) -> tuple[dict, dict[str, torch.Tensor] | None]:
    """One closed-loop episode of the policy; with ``job.label``, the expert's chunk at every decision."""
    from fabrivla_rl.collectors.demos import scene_for
    from fabrivla_rl.envs.cloning import cloned, expert_lookahead

    loaded, env, expert = _policy_and_env(job, task)
    scene = scene_for({"scene_mix": dict(job.scene_mix)}, seed)
    if scene:  # the demonstrations' scene mix (e.g. day/night lighting), by the same seed rule
        env.base_env.request_scene(**scene)
    horizon = loaded.module.config.head.horizon if hasattr(loaded.module, "config") else loaded.n_exec
    td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))
    rows: dict[str, list] = {"frames": [], "state": [], "actions": [], "pad": []}
    decision, steps, success = 0, 0, False
    while True:
        if job.label:
            with cloned(env):
                reference = expert_lookahead(env, expert, td, horizon)
            pad = reference.isnan().any(-1)
            last = reference[~pad][-1]
            rows["actions"].append(torch.where(pad[:, None], last, reference))
            rows["pad"].append(pad)
            rows["frames"].append(torch.stack([td.get(keys.IMAGE_KEY).get(c) for c in loaded.cameras]))
            rows["state"].append(td.get(keys.STATE_KEY).float())
        td.set(keys.NOISE_SEED_KEY, torch.tensor(decision_noise_seed(seed, decision, job.noise_salt)))
        out = env.step(loaded.module(td))["next"]
        decision += 1
        steps += int(out.get(keys.EXECUTED_STEPS_KEY))
        success = success or bool(out.get(keys.PREFIX_SUCCESS_KEY, out.get(keys.SUCCESS_KEY)).any())
        if out.get("done").item():
            break
        td = out
    record = {
        "task": task,
        "seed": int(seed),
        "success": success,
        "steps": steps,
        "decisions": decision,
        "policy": loaded.fingerprint,
        "labelled": job.label,
        "scene": scene,
    }
    labels = {k: torch.stack(v) for k, v in rows.items()} if job.label else None
    return record, labels


def _commit(root: Path, job: LabelJob, task: str, seed: int) -> dict:
    from safetensors.torch import save_file

    record, labels = run_episode(job, task, seed)

    def write(tmp: Path) -> None:
        tmp.mkdir(parents=True)
        if labels is not None:
            save_file({k: v.contiguous() for k, v in labels.items()}, str(tmp / LABELS))
        (tmp / EPISODE).write_text(json.dumps(record, indent=2))

    commit_directory(episode_dir(root, task, seed), write)
    return record


def episode_dir(root: Path, task: str, seed: int) -> Path:
    return Path(root) / task / f"{int(seed):06d}"


def label_episodes(job: LabelJob, out: str | Path, *, progress: bool = True) -> list[dict]:
    """Run (and label) every episode of ``job`` into ``out``, resuming; returns the episode records."""
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    settings = asdict(job) | {"tasks": list(job.tasks), "scene_mix": {k: list(v) for k, v in job.scene_mix}}
    settings.pop("workers")
    manifest = root / "job.json"
    if manifest.exists() and json.loads(manifest.read_text()) != settings:
        raise DataError(f"{root} holds episodes of another job; use a new directory")
    manifest.write_text(json.dumps(settings, indent=2))
    for task_dir in (p for p in root.iterdir() if p.is_dir()):
        remove_partial_writes(task_dir, ".tmp-*")
    done = [d for d in root.glob("*/[0-9]*") if d.is_dir()]
    corrupt = quarantine_corrupt(done)
    if corrupt:
        print(f"{len(corrupt)} committed episode(s) changed after their commit and will be rerun")
    todo = [(t, s) for t in job.tasks for s in job.seeds() if not (episode_dir(root, t, s) / EPISODE).exists()]
    total = len(job.tasks) * job.episodes
    what = "DAgger labels" if job.label else "closed loop"
    bar = tqdm(total=total, initial=total - len(todo), desc=what, unit="ep", disable=not progress)
    try:
        if job.workers <= 1:
            for task, seed in todo:
                _commit(root, job, task, seed)
                bar.update()
        else:
            from fabrivla_rl.envs.rendering import render_threads_per_worker

            ctx = mp.get_context("spawn")
            with (
                render_threads_per_worker(job.workers),
                ProcessPoolExecutor(
                    job.workers,
                    mp_context=ctx,
                    initializer=_quiet_worker,
                    initargs=(budget("policy-in-workers", env_workers=job.workers).worker_threads,),
                ) as pool,
            ):
                futures = [pool.submit(_commit, root, job, t, s) for t, s in todo]
                try:
                    for future in as_completed(futures):
                        future.result()
                        bar.update()
                except BaseException:
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
    finally:
        bar.close()
    return episode_records(root, job)


def _quiet_worker(threads: int) -> None:
    from fabrivla_rl.collectors.orphans import exit_with_parent

    set_torch_threads(threads)
    exit_with_parent()


def episode_records(root: str | Path, job: LabelJob) -> list[dict]:
    return [json.loads((episode_dir(root, t, s) / EPISODE).read_text()) for t in job.tasks for s in job.seeds()]


def load_labels(root: str | Path, suite: str):
    """Every labelled episode under ``root`` as :class:`~fabrivla_rl.policies.fabrivla.data.ChunkSamples`."""
    from safetensors.torch import load_file

    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.policies.fabrivla.data import ChunkSamples

    table = get_suite(suite)
    parts: dict[str, list] = {"frames": [], "state": [], "actions": [], "pad": [], "task": [], "seed": []}
    for path in sorted(Path(root).glob(f"*/[0-9]*/{LABELS}")):
        record = json.loads((path.parent / EPISODE).read_text())
        labels = load_file(str(path))
        n = labels["actions"].shape[0]
        for key in ("frames", "state", "actions", "pad"):
            parts[key].append(labels[key])
        parts["task"].append(torch.full((n,), table.tasks.index(record["task"])))
        parts["seed"].append(torch.full((n,), record["seed"]))
    if not parts["frames"]:
        raise DataError(f"{root} holds no DAgger labels")
    return ChunkSamples(
        frames=torch.cat(parts["frames"]),
        state=torch.cat(parts["state"]),
        actions=torch.cat(parts["actions"]),
        action_is_pad=torch.cat(parts["pad"]),
        task_index=torch.cat(parts["task"]),
        episode_seed=torch.cat(parts["seed"]),
        tasks=tuple(table.tasks),
        task_instructions=tuple(table.instructions[t] for t in table.tasks),
    )


__all__ = ["LabelJob", "decision_noise_seed", "episode_records", "label_episodes", "load_labels", "run_episode"]
