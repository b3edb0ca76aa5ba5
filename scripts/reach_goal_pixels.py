"""How many pixels of Meta-World reach's goal does the policy's camera see?

Renders the reset frame of five eval-split layouts twice, once with the goal site transparent, and
counts the pixels that change (sum of |RGB difference| > 30). Usage:
``MUJOCO_GL=osmesa .venv/bin/python scripts/reach_goal_pixels.py [SIZE ...]`` (default 112 224).
"""

import sys

import numpy as np
import torch
from tensordict import TensorDict

from fabrivla_rl import keys
from fabrivla_rl.envs.factory import make_control_env
from fabrivla_rl.envs.suite import get_suite


def goal_pixels(size: int, seeds) -> list[int]:
    env = make_control_env("mt50", "reach-v3", cameras=("corner2",), image_size=(size, size), render_preset="fast")
    base = getattr(env, "base_env", env)
    sim = base._sim
    site = sim.model.site("goal").id
    counts = []
    for seed in seeds:
        td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))
        shown = td["observation", "image", "corner2"].numpy().astype(int)
        rgba = sim.model.site_rgba[site].copy()
        sim.model.site_rgba[site, 3] = 0.0
        hidden = base._renderer.render(sim.data)["corner2"].numpy().astype(int)
        sim.model.site_rgba[site] = rgba
        counts.append(int((np.abs(shown - hidden).sum(0) > 30).sum()))
    env.close()
    return counts


if __name__ == "__main__":
    torch.set_num_threads(1)
    split = get_suite("mt50").layouts.split("eval")
    seeds = [split.seed(i) for i in range(5)]
    for size in [int(s) for s in sys.argv[1:]] or [112, 224]:
        counts = goal_pixels(size, seeds)
        print(f"{size}x{size}: goal pixels per reset frame {counts} of {size * size} ({np.mean(counts) / size**2:.3%})")
