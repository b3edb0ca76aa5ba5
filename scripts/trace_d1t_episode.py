"""Trace one D1-T closed-loop episode of a policy: at every decision the finger opening, the grip
point, the cube and the tray, the policy's first gripper command against the expert's, and the
largest arm-joint difference of the two first actions (normalised units).

Usage: ``MUJOCO_GL=osmesa .venv/bin/python scripts/trace_d1t_episode.py CKPT SEED [SPLIT]``
(SEED: a layout seed of SPLIT, default dev, e.g. 100000). Day lighting, the policy's own N.
"""

import sys

import numpy as np
import torch
from tensordict import TensorDict

from fabrivla_rl import keys
from fabrivla_rl.collectors.dagger import LabelJob, _policy_and_env, decision_noise_seed


def trace(checkpoint: str, seed: int, split: str = "dev") -> bool:
    job = LabelJob(checkpoint, "d1t", ("cube_to_tray",), split, 1, label=False, workers=0)
    loaded, env, expert = _policy_and_env(job, "cube_to_tray")
    td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))
    for decision in range(10_000):
        p = td.get(keys.PRIVILEGED_KEY).get("observation").numpy()
        wanted = expert.act(p)
        td.set(keys.NOISE_SEED_KEY, torch.tensor(decision_noise_seed(seed, decision, 0)))
        out = loaded.module(td)
        first = out.get(keys.ACTION_KEY)[0].numpy()
        print(
            f"d{decision:2d} opening={p[6]:.4f} grip={np.round(p[7:10], 3)} cube={np.round(p[10:13], 3)} "
            f"tray={np.round(p[17:19], 3)} gripper policy={first[6]:+.2f} expert={wanted[6]:+.2f} "
            f"max|arm diff|={np.abs(first[:6] - wanted[:6]).max():.3f}"
        )
        td = env.step(out)["next"]
        if td.get("done").item():
            return bool(td.get(keys.SUCCESS_KEY).any())
    return False


if __name__ == "__main__":
    torch.set_num_threads(1)
    print("success" if trace(sys.argv[1], int(sys.argv[2]), *sys.argv[3:4]) else "failure")
