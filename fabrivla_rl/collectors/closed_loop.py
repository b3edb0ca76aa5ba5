"""A plain closed-loop success check: one decision env per task, episodes run in turn.

The parallel, buffered collectors of the evaluation protocol build on the same pieces;
this is the small serial loop that training reports use.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from fabrivla_rl import keys
from fabrivla_rl.envs.factory import make_decision_env
from fabrivla_rl.envs.seeds import split_range


def closed_loop_success(policy, tasks, episodes: int, **kwargs) -> dict[str, float]:
    """Success rate per task over ``episodes`` seeds of a split (see :func:`run_episodes`)."""
    outcomes = run_episodes(lambda task: policy, tasks, episodes, **kwargs)
    return {task: sum(flags) / len(flags) for task, flags in outcomes.items()}


def run_episodes(policy_for, tasks, episodes: int, *, n_exec: int, cameras, image_size: int,
                 split: str = "eval", progress: bool = True) -> dict[str, list[bool]]:  # fmt: skip
    """Success flag of every episode; ``policy_for(task)`` gives the policy (noise seeded per decision)."""
    seeds = [split_range(split).seed(i) for i in range(episodes)]
    outcomes = {}
    bar = tqdm(total=len(tasks) * episodes, desc="closed loop", unit="ep", disable=not progress)
    for task in tasks:
        env = make_decision_env(task, n_exec=n_exec, cameras=tuple(cameras), image_size=(image_size, image_size))
        policy = policy_for(task)
        flags = []
        for seed in seeds:
            td = env.reset(TensorDict({keys.EPISODE_SEED_KEY: seed}))
            decision = 0
            while True:
                td.set(keys.NOISE_SEED_KEY, torch.tensor([seed * 1000 + decision]))
                td = env.step(policy(td))["next"]
                decision += 1
                if td["done"].item():
                    flags.append(bool(td[keys.PREFIX_SUCCESS_KEY].item()))
                    break
            bar.update()
            bar.set_postfix(success=f"{sum(flags)}/{len(flags)}")
        outcomes[task] = flags
        env.close()
    bar.close()
    return outcomes
