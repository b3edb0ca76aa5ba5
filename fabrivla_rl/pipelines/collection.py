"""Closed-loop collection of a plan with a described policy (the ``collect`` command)."""

from __future__ import annotations

from dataclasses import dataclass, replace

from fabrivla_rl.collectors import CollectConfig, build_plan, check_plan, collect
from fabrivla_rl.collectors.closed_loop_collector import estimate_seconds
from fabrivla_rl.data import RunPlan
from fabrivla_rl.envs.suite import DEFAULT_SUITE
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.policies.loading import BUILT_IN_POLICIES, LoadedPolicy, load_collection_policy, policy_factory


@dataclass
class PlanRequest:
    """A plan to build (``tasks`` x ``splits`` x ``episodes`` x ``conditions``) or to load (``plan``)."""

    suite: str | None = DEFAULT_SUITE  # None: the policy's (run_collection)
    tasks: str = "easy"
    episodes: int = 1
    splits: tuple[str, ...] = ("eval",)
    conditions: tuple[str, ...] = ("nominal",)
    first_episode: int = 0
    plan: str | None = None  # a plan.json

    def build(self) -> RunPlan:
        if self.plan:
            return check_plan(RunPlan.load(self.plan))
        return build_plan(
            self.suite,
            self.tasks,
            self.episodes,
            splits=self.splits,
            conditions=self.conditions,
            first_episode=self.first_episode,
        )


def duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def run_plan(plan: RunPlan, out, loaded: LoadedPolicy, config: CollectConfig, progress: bool = True, say=print) -> dict:
    """Collect ``plan`` into ``out`` with ``loaded``, saying the estimated time first.

    Without a ``config.render_preset`` a learned policy renders with its checkpoint's preset;
    another preset asked for explicitly is honoured with a one-line warning.
    """
    from fabrivla_rl.envs.rendering import preset_for

    asked = config.render_preset
    config = replace(
        config,
        n_exec=loaded.n_exec,
        cameras=tuple(loaded.cameras),
        policy=loaded.label,
        render_preset=preset_for(loaded.render_preset, asked),
    )  # a checkpoint sees its own frames by default
    config = config.for_suite(plan.suite)
    if loaded.render_preset is not None and loaded.render_preset != config.render_preset and config.cameras:
        say(
            f"warning: {loaded.label} was trained on '{loaded.render_preset}' frames; this run renders with "
            f"'{config.render_preset}' (--render-preset {loaded.render_preset} to match)"
        )
    if config.layout == "vectorized":  # a batched GPU simulator: no CPU estimate applies
        say(
            f"{len(plan)} episodes ({loaded.label}); one batched simulator per task, {config.workers} sub-env slot(s)",
            flush=True,
        )
    else:
        estimate = estimate_seconds(len(plan), config, loaded.per_query_s)
        say(
            f"{len(plan)} episodes ({loaded.label}); {config.workers} worker(s), {config.backend} backend; "
            f"estimated at most {duration(estimate)}",
            flush=True,
        )
    summary = collect(plan, out, loaded.module, config, policy_factory=loaded.factory, progress=progress)
    if summary["corrupt"]:
        say(
            f"{len(summary['corrupt'])} committed episode(s) changed after their commit and were rerun: "
            f"{sorted(summary['corrupt'])}"
        )
    if summary["already_done"]:
        say(f"resumed: {summary['already_done']} of {summary['planned']} episodes were already on disk")
    return summary


def run_collection(
    request: PlanRequest,
    out,
    policy: str,
    config: CollectConfig,
    *,
    n_exec=None,
    noise_std=None,
    cameras=None,
    jcac=None,
    progress: bool = True,
    say=print,
) -> dict:
    """Load the policy, build the plan, collect it; return the collector's summary.

    ``request.suite=None``: a checkpoint's own suite (the scripted expert's default: MT50).
    """
    checkpoint = policy_factory(policy) is None  # a checkpoint knows its suite; a factory may be told it
    suite = request.suite or (DEFAULT_SUITE if policy in BUILT_IN_POLICIES else None)
    loaded = load_collection_policy(
        policy, suite=None if checkpoint else suite, n_exec=n_exec, noise_std=noise_std, cameras=cameras, jcac=jcac
    )
    plan = replace(request, suite=suite or loaded.suite).build()
    if plan.suite != loaded.suite:
        raise ConfigurationError(f"{policy} is a policy for suite '{loaded.suite}'; this plan is for '{plan.suite}'")
    return run_plan(plan, out, loaded, config, progress=progress, say=say)
