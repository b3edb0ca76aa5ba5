"""Cost of one LIBERO decision (H_e = 5 control steps, two 128² cameras): TorchRL's wrapper vs ours.

``torchrl``: :class:`torchrl.envs.LiberoWrapper` on the same scene, as it comes: robosuite
computes both camera observables at every control step, so a decision renders 5 × 2 frames.
``ours``: :class:`~fabrivla_rl.envs.suites.libero.env.LiberoSuiteEnv` under the chunk
executor: camera observables off, one render per decision (2 frames). Same task, same
initial state, same actions (the scripted expert's, replayed), alternating rounds. Reports
the median seconds per decision of each and their ratio.

    python benchmarks/bench_libero.py [--decisions 20] [--rounds 3] [--out benchmarks/results/bench_libero.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

import fabrivla_rl  # noqa: F401
from fabrivla_rl import keys
from fabrivla_rl.envs import get_suite, make_decision_env

TASK = "place_the_tomato_sauce_on_the_plate_beside_the_wine_bottle"
SIZE = 128


def expert_actions(n: int) -> np.ndarray:
    suite = get_suite("libero-safety")
    env, expert = suite.make_env(TASK, cameras=()), suite.make_expert(TASK)
    p = env.reset(TensorDict({keys.EPISODE_SEED_KEY: 0}))[keys.PRIVILEGED_OBS_KEY].numpy()
    actions = []
    for _ in range(n):
        actions.append(expert.act(p))
        env.control_step(actions[-1])
        p = env.control_output(False)[keys.PRIVILEGED_OBS_KEY].numpy()
    env.close()
    return np.asarray(actions, dtype=np.float32)


def torchrl_wrapper():
    from libero.libero.envs import OffScreenRenderEnv
    from torchrl.envs import LiberoWrapper

    from fabrivla_rl.envs.suites.libero.env import load_initial_states
    from fabrivla_rl.envs.suites.libero.tasks import SAFETY_TASKS

    spec = SAFETY_TASKS[TASK]
    sim = OffScreenRenderEnv(bddl_file_name=str(spec.bddl), camera_heights=SIZE, camera_widths=SIZE, hard_reset=False)
    return LiberoWrapper(
        sim,
        init_states=load_initial_states(spec),
        init_state_mode="fixed",
        init_state_id=0,
        wrist_camera="robot0_eye_in_hand",
    )


def time_torchrl(env, actions: np.ndarray, n_exec: int) -> float:
    env.reset()
    t0 = time.perf_counter()
    for a in actions:
        env.step(TensorDict({"action": torch.from_numpy(a)}))
    return (time.perf_counter() - t0) / (len(actions) // n_exec)


def time_ours(env, actions: np.ndarray, n_exec: int) -> float:
    env.reset(TensorDict({keys.EPISODE_SEED_KEY: 0}))
    chunks = torch.from_numpy(actions).reshape(-1, n_exec, actions.shape[-1])
    t0 = time.perf_counter()
    for chunk in chunks:
        env.step(TensorDict({keys.ACTION_KEY: chunk}))
    return (time.perf_counter() - t0) / len(chunks)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default="benchmarks/results/bench_libero.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    n_exec = 5
    actions = expert_actions(args.decisions * n_exec)
    theirs = torchrl_wrapper()
    ours = make_decision_env("libero-safety", TASK, n_exec=n_exec, image_size=(SIZE, SIZE), render_preset="legacy")
    times = {"torchrl": [], "ours": []}
    for _ in range(args.rounds):
        times["torchrl"].append(time_torchrl(theirs, actions, n_exec))
        times["ours"].append(time_ours(ours, actions, n_exec))
    result = {name: {"median_s_per_decision": statistics.median(v), "rounds": v} for name, v in times.items()}
    result["ratio_torchrl_over_ours"] = (
        result["torchrl"]["median_s_per_decision"] / result["ours"]["median_s_per_decision"]
    )
    result["settings"] = {
        "task": TASK,
        "n_exec": n_exec,
        "cameras": 2,
        "image_size": SIZE,
        "decisions": args.decisions,
        "torch_threads": torch.get_num_threads(),
        "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS"),
        "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
        "render_preset": "legacy (LIBERO's own)",
    }
    for name in ("torchrl", "ours"):
        print(f"{name:8s} {result[name]['median_s_per_decision'] * 1000:7.1f} ms per decision")
    print(f"ratio torchrl / ours: {result['ratio_torchrl_over_ours']:.2f}x")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
