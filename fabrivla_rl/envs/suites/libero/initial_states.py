"""Draw the safety tasks' fixed initial states with LIBERO's own placement sampler, as ``.npz``.

Each state is the flattened MuJoCo state right after a reset of the task's scene with
NumPy's global generator seeded ``seed_base + i`` (robosuite's placement samplers draw
from it), which is what LIBERO's shipped init states are. Stored under ``states`` with
the seeds beside them, without pickle. Regenerate (overwrites the committed files) with:

    python -m fabrivla_rl.envs.suites.libero.initial_states
"""

from __future__ import annotations

import zlib

import numpy as np
from tqdm.auto import tqdm

from fabrivla_rl.envs.suites.libero.tasks import SAFETY_STATES, SAFETY_TASKS, TaskFile


def draw_initial_states(task: TaskFile, count: int, seed_base: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(states (count, D), seeds (count,))`` of ``task`` drawn by its scene's placement sampler."""
    from fabrivla_rl.envs.suites.libero.env import _require_libero

    OffScreenRenderEnv = _require_libero()
    base = zlib.crc32(task.name.encode()) % 1_000_000 if seed_base is None else seed_base
    env = OffScreenRenderEnv(
        bddl_file_name=str(task.bddl), use_camera_obs=False, hard_reset=False, camera_heights=32, camera_widths=32
    )
    seeds = np.arange(base, base + count, dtype=np.int64)
    try:
        states = []
        for seed in tqdm(seeds, desc=task.name[:40], leave=False):
            env.seed(int(seed))
            env.reset()
            states.append(env.get_sim_state().copy())
    finally:
        env.close()
    return np.stack(states), seeds


def main() -> None:
    for task in SAFETY_TASKS.values():
        states, seeds = draw_initial_states(task, SAFETY_STATES)
        task.init_states.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(task.init_states, states=states, seeds=seeds)
        print(f"{task.init_states}: {states.shape}")


if __name__ == "__main__":
    main()
