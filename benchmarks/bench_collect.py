"""Closed-loop collection throughput (decisions/s), measured side by side in one run.

(a) our collector (TorchRL ``Collector`` over a ``ParallelEnv`` of plan envs, batched
    policy calls, episode-atomic buffers on disk) vs a plain ``gymnasium`` vector-env
    loop running the same policy on the same tasks, with the same render schedule (one
    frame per decision, after the H_e-th control step) and the same batched policy calls;
    1 env (``SyncVectorEnv``) and 2 envs (``AsyncVectorEnv``, spawned processes);
(b) our collector with one vs two workers;
(c) two workers with batched policy forwards (one call per step in this process) vs
    per-env forwards (``MultiSyncCollector``: a policy copy per worker, batch 1).

Two ways of measuring, both reported:

* **interleaved turns** (the steady-state ratios of (a)): ours and the gymnasium loop
  run at the same time in two threads of this process and take turns of one episode's
  worth of policy calls (:mod:`turns`), so both meet the same machine conditions; each
  pair of neighbouring turns gives one ratio; median and bootstrap 95 % interval;
* **rounds**: every configuration runs the same number of decisions on its own, in
  interleaved rounds (medians reported), end to end (construction, worker start-up and,
  for ours, the buffer writes included) and steady (from the first batch to the last).

Default policy: the ``small`` FabriVLA config with random weights (episodes then run to
the horizon, so each episode is exactly max_steps / H_e decisions).

Usage: python benchmarks/bench_collect.py [--threads 1] [--rounds 3] [--turn-episodes 30] [--policy small|expert]
"""

from __future__ import annotations

import fabrivla_rl  # noqa: F401  (GL backend first)

# isort: split
import argparse
import functools
import json
import os
import shutil
import statistics
import tempfile
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from turns import Turns, median_with_ci

from fabrivla_rl import keys
from fabrivla_rl.collectors import CollectConfig, build_plan, collect
from fabrivla_rl.collectors.idle import IDLE
from fabrivla_rl.envs.rendering import CameraRenderer, render_threads_per_worker
from fabrivla_rl.envs.seeds import layout_rng, split_range
from fabrivla_rl.envs.suites.mt50 import INSTRUCTIONS, TASKS
from fabrivla_rl.envs.suites.mt50.env import ROTATE_180, make_simulator
from fabrivla_rl.keys import PLAN_ITEM_KEY as ITEM_KEY

# one task, so that neither side builds simulators after start-up (a plan env switching
# tasks builds the new task's simulator at that reset: ~0.5 s, once per task and worker)
BENCH_TASKS = ("reach-v3",)
#: Both sides render with the same preset: this benchmark compares pipelines, not render
#: settings (bench_render.py and bench_closed_loop.py measure those).
BENCH_PRESET = "legacy"


class GymDecisionEnv(gym.Env):
    """The plain baseline: a raw Meta-World sim whose step runs an (H_e, 4) prefix and renders once."""

    def __init__(self, task: str, n_exec: int, camera: str, size: int, max_steps: int):
        self.task, self.n_exec, self.max_steps = task, n_exec, max_steps
        self.sim = make_simulator(task)
        self.renderer = CameraRenderer(
            self.sim.model, (camera,), size, size, rotate_180=ROTATE_180, preset=BENCH_PRESET
        )
        self.camera = camera
        self.episode = 0
        self.observation_space = gym.spaces.Dict(
            {
                "image": gym.spaces.Box(0, 255, (3, size, size), np.uint8),
                "state": gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
                "privileged": gym.spaces.Box(-np.inf, np.inf, (39,), np.float64),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (n_exec, 4), np.float32)

    def _obs(self, obs):
        image = self.renderer.render(self.sim.data)[self.camera].numpy()
        return {"image": image, "state": obs[:4].astype(np.float32), "privileged": obs}

    def reset(self, *, seed=None, options=None):
        self.sim.np_random = layout_rng(self.task, split_range("eval").seed(self.episode))
        self.episode += 1
        obs, _ = self.sim.reset()
        self.t = 0
        return self._obs(obs), {}

    def step(self, prefix):
        success = False
        for action in prefix:
            obs, reward, _, _, info = self.sim.step(np.clip(action, -1.0, 1.0).astype(np.float64))
            self.t += 1
            success = bool(info["success"])
            if success or self.t >= self.max_steps:
                break
        return self._obs(obs), float(reward), success, self.t >= self.max_steps, {}


def render_here_first() -> None:
    """Create this process's first GL context now, with llvmpipe's default thread count.

    llvmpipe fixes a process's render threads when it creates its first context, and
    ``AsyncVectorEnv`` builds one env in this process (for its spaces) inside
    ``render_threads_per_worker``, which lowers the count for the workers it spawns: the
    in-process (1-env) configurations measured after it would render with a worker's share.
    """
    sim = make_simulator(BENCH_TASKS[0])
    sim.reset()
    CameraRenderer(sim.model, ("corner2",), 16, 16).render(sim.data)


def _make_gym_env(task, n_exec, camera, size, max_steps):
    import fabrivla_rl  # noqa: F401, F811

    return GymDecisionEnv(task, n_exec, camera, size, max_steps)


def gym_loop(policy, envs: int, decisions: int, n_exec: int, camera: str, size: int, max_steps: int) -> float:
    """Decisions/s of a plain gymnasium vector-env loop with batched policy calls."""
    tasks = [BENCH_TASKS[i % len(BENCH_TASKS)] for i in range(envs)]
    fns = [functools.partial(_make_gym_env, task, n_exec, camera, size, max_steps) for task in tasks]
    t0 = time.perf_counter()
    mode = gym.vector.AutoresetMode.SAME_STEP
    with render_threads_per_worker(envs):
        vec = (
            gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
            if envs == 1
            else gym.vector.AsyncVectorEnv(fns, context="spawn", autoreset_mode=mode)
        )
    obs, _ = vec.reset()
    started = time.perf_counter()
    task_index = torch.tensor([TASKS.index(task) for task in tasks])
    done, step = 0, 0
    while done < decisions:
        td = TensorDict(
            {
                keys.OBSERVATION_KEY: {
                    "image": {camera: torch.from_numpy(obs["image"])},
                    "state": torch.from_numpy(obs["state"]),
                },
                keys.PRIVILEGED_OBS_KEY: torch.from_numpy(obs["privileged"]),
                keys.INSTRUCTION_KEY: [INSTRUCTIONS[task] for task in tasks],
                keys.NOISE_SEED_KEY: torch.arange(envs) + 1000 * step,
                ("plan", "task_index"): task_index,
            },
            batch_size=[envs],
        )
        prefix = policy(td).get(keys.ACTION_KEY).numpy()
        obs, _, _, _, _ = vec.step(prefix)
        if step == 0:  # like ours: the rate after the first batch
            first_step_s = time.perf_counter() - started
        done += envs
        step += 1
    end = time.perf_counter()
    vec.close()
    return {
        "end_to_end": done / (time.perf_counter() - t0),
        "steady": (done - envs) / (end - started - first_step_s),
        "startup_s": started - t0 + first_step_s,
        "decisions": done,
    }


def ours(
    policy,
    policy_factory,
    workers: int,
    layout: str,
    episodes: int,
    n_exec: int,
    camera: str,
    size: int,
    max_steps: int,
) -> tuple[float, int]:
    out = Path(tempfile.mkdtemp(prefix="bench_collect_"))
    try:
        plan = build_plan("mt50", list(BENCH_TASKS), episodes)
        config = CollectConfig(
            n_exec=n_exec,
            cameras=(camera,),
            image_size=size,
            max_episode_steps=max_steps,
            workers=workers,
            layout=layout,
            render_preset=BENCH_PRESET,
        )
        t0 = time.perf_counter()
        if layout == "per-env":  # each worker builds its own copy (transformers hooks do not pickle)
            summary = collect(plan, out, None, config, policy_factory=policy_factory, progress=False)
        else:
            summary = collect(plan, out, policy, config, progress=False)
        total = time.perf_counter() - t0
        return {
            "end_to_end": summary["decisions"] / total,
            "steady": summary["steady_decisions_per_s"],
            "startup_s": summary["startup_s"],
            "decisions": summary["decisions"],
        }
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _real_decisions(td) -> int:
    """Rows of a batch that belong to an episode (envs idle after the plan ran out excluded)."""
    return int((td.get(ITEM_KEY) != IDLE).sum())


def interleaved(policy, envs: int, episodes: int, n_exec: int, camera: str, size: int, max_steps: int) -> dict:
    """Ours (batched, ``envs`` workers) and the gymnasium loop in alternating turns of one episode each."""
    decisions_per_episode = -(-max_steps // n_exec)
    turns = Turns(("ours", "gym"), calls=decisions_per_episode)
    failures = []

    def run(name, job):
        try:
            job()
        except BaseException as err:  # reported below; the other pipeline must not wait for this one
            failures.append(f"{name}: {err!r}")
        finally:
            turns.finish(name)

    out = Path(tempfile.mkdtemp(prefix="bench_collect_"))
    config = CollectConfig(
        n_exec=n_exec,
        cameras=(camera,),
        image_size=size,
        max_episode_steps=max_steps,
        workers=envs,
        render_preset=BENCH_PRESET,
    )
    ours_job = functools.partial(
        collect,
        build_plan("mt50", list(BENCH_TASKS), episodes),
        out,
        turns.gate("ours", policy, _real_decisions),
        config,
        progress=False,
    )
    gym_job = functools.partial(
        gym_loop, turns.gate("gym", policy), envs, episodes * decisions_per_episode, n_exec, camera, size, max_steps
    )
    threads = [threading.Thread(target=run, args=(name, job)) for name, job in (("ours", ours_job), ("gym", gym_job))]
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        shutil.rmtree(out, ignore_errors=True)
    if failures:
        raise RuntimeError("; ".join(failures))
    ratios = turns.paired_ratios()
    rates = {name: statistics.median(t.rate for t in turns.full(name)) for name in turns.names}
    return {
        "turn_decisions": decisions_per_episode * envs,
        "paired_ratios": ratios,
        "ratio": median_with_ci(ratios),
        "median_turn_rates": rates,
    }


def _median(values: list[dict]) -> dict:
    return {k: statistics.median(v[k] for v in values) for k in values[0]}


def _line(r: dict) -> str:
    return (
        f"steady {r['steady']:6.2f} decisions/s, end to end {r['end_to_end']:6.2f} "
        f"(start-up {r['startup_s']:.1f} s, {r['decisions']} decisions)"
    )


def paired_ratios(samples: dict) -> dict:
    """Ours vs gymnasium at 2 envs within each round (the pair ran minutes apart, so drift cancels)."""
    pairs = list(zip(samples["ours_2_batched"], samples["gym_2_async"]))
    return {kind: [ours[kind] / gym[kind] for ours, gym in pairs] for kind in ("steady", "end_to_end")}


def make_module(name: str):
    import fabrivla_rl  # noqa: F401, F811

    return make_policy(name)[0]


def make_policy(name: str):
    if name == "expert":
        from fabrivla_rl.policies import NoisyExpertPolicy

        return NoisyExpertPolicy("mt50", 5, 0.1), 5
    from fabrivla_rl.policies.fabrivla import FabriVLA, FabriVLAPolicy, preset
    from fabrivla_rl.policies.fabrivla.processor import word_tokenizer

    torch.manual_seed(0)
    model = FabriVLA(preset(name))
    model.action_norm.fit(torch.tensor([[-1.0] * 4, [1.0] * 4]))
    model.state_norm.fit(torch.tensor([[-0.5, 0.3, 0.0, -1.0], [0.5, 0.9, 0.3, 1.0]]))
    return FabriVLAPolicy(model, word_tokenizer(256)), model.config.n_exec


def rounds(args, policy, n_exec: int) -> dict:
    """Every configuration on its own, ``args.rounds`` times in rotated order; medians and ratios."""
    camera, size, steps, result = "corner2", args.image_size, args.max_steps, {}
    configs = {
        "ours_1": lambda: ours(policy, factory, 1, "batched", args.episodes, n_exec, camera, size, steps),
        "ours_2_batched": lambda: ours(policy, factory, 2, "batched", args.episodes, n_exec, camera, size, steps),
        "ours_2_per_env": lambda: ours(policy, factory, 2, "per-env", args.episodes, n_exec, camera, size, steps),
        "gym_1": lambda: gym_loop(policy, 1, args.episodes * decisions_per_episode, n_exec, camera, size, steps),
        "gym_2_async": lambda: gym_loop(policy, 2, args.episodes * decisions_per_episode, n_exec, camera, size, steps),
    }
    factory = functools.partial(make_module, args.policy)
    decisions_per_episode = -(-steps // n_exec)  # random-weight policies never succeed early
    samples = {name: [] for name in configs}
    for r in range(args.rounds):  # interleaved rounds, order rotated: drift hits every configuration
        names = list(configs)[r % len(configs) :] + list(configs)[: r % len(configs)]
        for name in names:
            torch.set_num_threads(args.threads)  # (collectors restore it; pinned here all the same)
            samples[name].append(configs[name]())
            print(f"round {r + 1} {name:16s} {_line(samples[name][-1])}", flush=True)
    runs = {name: _median(values) for name, values in samples.items()}
    for name, run in runs.items():
        print(f"median {name:16s} {_line(run)}")
    result["runs"] = runs
    result["rounds"] = samples

    def ratio(a, b, kind="steady"):
        return runs[a][kind] / runs[b][kind]

    result["ratios_steady"] = {
        "ours_vs_gym_1_env": ratio("ours_1", "gym_1"),
        "ours_vs_gym_2_envs_batched": ratio("ours_2_batched", "gym_2_async"),
        "two_vs_one_worker_batched": ratio("ours_2_batched", "ours_1"),
        "batched_vs_per_env_2_workers": ratio("ours_2_batched", "ours_2_per_env"),
    }
    result["ratios_end_to_end"] = {
        k: ratio(*pair, kind="end_to_end")
        for k, pair in (
            ("ours_vs_gym_1_env", ("ours_1", "gym_1")),
            ("ours_vs_gym_2_envs_batched", ("ours_2_batched", "gym_2_async")),
            ("two_vs_one_worker_batched", ("ours_2_batched", "ours_1")),
            ("batched_vs_per_env_2_workers", ("ours_2_batched", "ours_2_per_env")),
        )
    }
    result["paired_ratios_per_round"] = paired_ratios(samples)
    for kind in ("steady", "end_to_end"):
        ratios = ", ".join(f"{k} {v:.2f}x" for k, v in result[f"ratios_{kind}"].items())
        print(f"threads={args.threads}, {kind}: {ratios}")
    for kind, values in result["paired_ratios_per_round"].items():
        print(f"ours vs gymnasium, 2 envs, per round ({kind}): " + " ".join(f"{v:.2f}x" for v in values))
    return result


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds; medians are reported")
    parser.add_argument("--episodes", type=int, default=12, help="episodes of reach-v3 per configuration and round")
    parser.add_argument(
        "--turn-episodes",
        type=int,
        default=30,
        help="episodes per pipeline in the interleaved-turns comparison (0: skip it)",
    )
    parser.add_argument("--policy", default="small", help="small, tiny or expert")
    parser.add_argument("--image-size", type=int, default=112)
    parser.add_argument("--max-steps", type=int, default=50)
    parser.add_argument("--out", default="benchmarks/results/bench_collect.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    render_here_first()
    policy, n_exec = make_policy(args.policy)
    camera, size, steps = "corner2", args.image_size, args.max_steps
    result = {
        "torch_threads": args.threads,
        "cpu_count": os.cpu_count(),
        "policy": args.policy,
        "n_exec": n_exec,
        "image_size": size,
        "max_steps": steps,
        "episodes": args.episodes,
        "tasks": list(BENCH_TASKS),
        "turn_episodes": args.turn_episodes,
    }
    if args.turn_episodes:
        result["interleaved"] = {}
        for envs in (2, 1):
            torch.set_num_threads(args.threads)
            r = interleaved(policy, envs, args.turn_episodes, n_exec, camera, size, steps)
            result["interleaved"][f"{envs}_env{'s' if envs > 1 else ''}"] = r
            ci = r["ratio"]["ci"]
            print(
                f"interleaved turns, {envs} env(s): ours vs gymnasium {r['ratio']['median']:.3f}x "
                f"(95% CI {ci[0]:.3f}-{ci[1]:.3f}, {r['ratio']['n']} pairs of {r['turn_decisions']}-decision turns; "
                f"turn medians ours {r['median_turn_rates']['ours']:.2f}, gym {r['median_turn_rates']['gym']:.2f} "
                "decisions/s)",
                flush=True,
            )
    if args.rounds:
        result.update(rounds(args, policy, n_exec))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
