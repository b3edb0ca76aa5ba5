"""Closed-loop evaluation of a policy on a suite's eval split (the ``eval`` command)."""

from __future__ import annotations

from pathlib import Path

from fabrivla_rl.collectors import CollectConfig, build_plan
from fabrivla_rl.data import RunBuffer
from fabrivla_rl.envs.suite import DEFAULT_SUITE
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.pipelines.collection import run_plan
from fabrivla_rl.pipelines.evaluation_report import report_from_run
from fabrivla_rl.policies.loading import load_collection_policy, policy_factory

PROFILES = {"quick": 1, "full": 10}


def evaluate_policy(
    policy: str,
    out,
    config: CollectConfig,
    *,
    suite: str | None = None,
    tasks: str = "all",
    profile: str = "full",
    episodes: int | None = None,
    split: str = "eval",
    jcac: str | None = None,
    progress: bool = True,
    say=print,
) -> dict:
    """Run the evaluation protocol; write ``eval.json``, ``eval.md`` and ``eval.png`` into ``out``.

    ``policy="expert"`` is the reference upper bound: the suite's scripted expert,
    reactive (H_e = 1), noiseless, state only; ``policy="random"`` the lower bound (seeded
    uniform prefixes at the suite's H_e). Buffers go to ``out/run``.
    """
    if profile not in PROFILES:
        raise ConfigurationError(f"unknown profile '{profile}'; choose quick or full")
    episodes = episodes or PROFILES[profile]
    if policy == "expert":
        suite = suite or DEFAULT_SUITE
        loaded = load_collection_policy("expert", suite=suite, n_exec=1, noise_std=0.0, cameras=())
        loaded.label = "scripted expert (reactive, H_e=1)"
    elif policy == "random":  # the lower bound, for suites without a scripted expert too
        suite = suite or DEFAULT_SUITE
        loaded = load_collection_policy("random", suite=suite, jcac=jcac)
    else:
        loaded = load_collection_policy(policy, suite=None if policy_factory(policy) is None else suite, jcac=jcac)
        if suite is not None and suite != loaded.suite:
            raise ConfigurationError(f"{policy} is a policy for suite '{loaded.suite}', not '{suite}'")
        suite = loaded.suite
    plan = build_plan(suite, tasks, episodes, splits=[split])
    out = Path(out)
    summary = run_plan(plan, out / "run", loaded, config, progress=progress, say=say)
    run = RunBuffer(out / "run")
    extra = {
        "policy": loaded.label,
        "policy_fingerprint": loaded.fingerprint,
        "episodes_per_task": episodes,
        "n_exec": loaded.n_exec,
        "integration_steps": loaded.integration_steps,
        "horizon": run.settings()["max_episode_steps"],
        "split": split,
        "seconds": summary["seconds"],
        "workers": config.workers,
    }
    return report_from_run(run, out, loaded.label, extra)
