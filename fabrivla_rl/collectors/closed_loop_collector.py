"""Parallel closed-loop collection of a run plan with TorchRL collectors, into a run buffer.

One collector frame is one decision (one policy query, one executed prefix). The
collector comes from the backend table of :mod:`fabrivla_rl.collectors.backends`
(single, batched, per-env, Ray), chosen from the config; the caller gives the policy as a
module and/or a picklable factory, and the backend takes what it needs.

Workers claim plan items at their resets; this process assembles the decision rows of
each episode from the yielded batches and commits the episode when its last decision
arrives (:class:`~fabrivla_rl.data.RunBuffer`). The collector runs with no frame budget
and stops when every pending plan item is on disk (the idle protocol of
:mod:`fabrivla_rl.collectors.idle`). A dead worker process is survived by rerunning the
episodes it may have killed one at a time (:func:`collect`).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

from tqdm.auto import tqdm

from fabrivla_rl.collectors.assembly import EpisodeAssembler
from fabrivla_rl.collectors.backends import (
    PolicySource,
    choose_backend,
    make_collector,
    start_ray,
    stop_ray,
    thread_budget,
)
from fabrivla_rl.collectors.claims import FileClaimBoard, RayClaimBoard
from fabrivla_rl.collectors.config import CollectConfig
from fabrivla_rl.collectors.idle import STALL_BATCHES, real_count
from fabrivla_rl.collectors.plan import check_plan
from fabrivla_rl.collectors.plan_env import PlanEnvFactory
from fabrivla_rl.collectors.vectorized import VectorPlanEnvFactory, check_vectorized
from fabrivla_rl.data.plan import RunPlan
from fabrivla_rl.data.run_buffer import RunBuffer
from fabrivla_rl.data.writer_lock import exclusive_writer
from fabrivla_rl.envs.suite import get_suite
from fabrivla_rl.errors import ConfigurationError, EnvError, FabriVLAError
from fabrivla_rl.threads import RECORD_FILE as THREADS_RECORD
from fabrivla_rl.threads import applied


def estimate_seconds(plan_size: int, config: CollectConfig, per_query_s: float) -> float:
    """An upper bound on the run time on this CPU: every episode runs to the horizon."""
    frame_s = 0.05 + 0.05 * (config.image_size / 224) ** 2  # OSMesa, measured on 2 cores
    # ~8 ms per decision of collector and inter-process overhead (measured: the reactive
    # expert, state only, ran 97 decisions/s on 2 workers)
    per_decision = 0.008 + config.n_exec * 0.0005 + len(config.cameras) * frame_s + per_query_s
    # an expert look-ahead by cloning: ~3.5 ms for H_e = 5 control steps (measured, state only)
    per_decision += config.reference_fraction * config.n_exec * 0.0007
    steps = config.n_exec
    if config.replan_monitor is not None or (
        config.replan_threshold is not None and config.replan_threshold != float("inf")
    ):
        steps = config.replan_steps  # at worst every prefix is cut short
    decisions = -(-config.max_episode_steps // steps)
    if config.stop_at_drawn:  # on-policy calibration episodes end at their drawn decision
        decisions = min(decisions, config.drawn_window)
    speedup = 1.0 if config.workers == 1 else min(config.workers, os.cpu_count() or 1) * 0.8
    startup = 1.0 if config.workers == 1 else 5.0  # spawning workers, building simulators
    return startup + plan_size * decisions * per_decision / max(speedup, 1.0)


def _check_latency_conditions(plan: RunPlan) -> None:
    """A latency budget runs on the lean path: no condition may act at control steps."""
    from fabrivla_rl.envs.conditions import perturbs_dynamics

    dynamic = sorted({it.condition for it in plan if perturbs_dynamics(it.condition)})
    if dynamic:
        raise ConfigurationError(
            f"a latency budget (latency_steps > 0) runs deferred tails on the simulator's own "
            f"control step; conditions that act at control steps ({', '.join(dynamic)}) "
            "cannot be combined with it"
        )


def _claim_board(config: CollectConfig, out: Path, pending: list[int]):
    if config.backend == "ray":
        return RayClaimBoard(pending)
    board = FileClaimBoard(out / ".claims")
    board.reset(pending)
    return board


class WorkerLost(RuntimeError):
    """A worker process died (a hard crash: the collector cannot go on as it is)."""

    in_flight: set[int] = set()


def _is_worker_death(err: BaseException) -> bool:
    text = f"{type(err).__name__}: {err}"
    return isinstance(err, (EOFError, BrokenPipeError, ConnectionResetError)) or any(
        marker in text for marker in (" dead", "process failed", "ActorDiedError", "RayActorError")
    )


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return f"{type(err).__name__}: {text.splitlines()[0] if text else ''}"


def _batches(collector):
    """The collector's batches; a dead worker becomes :class:`WorkerLost`, other failures one readable error."""
    iterator = iter(collector)
    while True:
        try:
            batch = next(iterator)
        except StopIteration:
            return
        except (KeyboardInterrupt, FabriVLAError):
            raise
        except Exception as err:
            if _is_worker_death(err):
                raise WorkerLost(_first_line(err)) from err
            raise EnvError(
                f"collection stopped: {_first_line(err)}; complete episodes are kept — rerun the same command to resume"
            ) from err
        yield batch


#: Seconds between progress-bar redraws while no episode ends (the decision count goes on).
PROGRESS_REFRESH_S = 1.0


@dataclass
class _Progress:
    bar: object
    t0: float
    first_batch_at: float | None = None
    rows_after_first: int = 0  # for the steady-state rate (start-up excluded)
    last_batch_at: float | None = None  # after filing the last batch (worker shutdown excluded)
    rows: int = 0  # decisions filed so far, of finished and running episodes (the live rate)
    refreshed_at: float = 0.0


def _run_attempt(
    items: list[int],
    config: CollectConfig,
    plan: RunPlan,
    out: Path,
    assembler: EpisodeAssembler,
    progress: _Progress,
    policy: PolicySource,
    backend: str,
) -> None:
    """Run ``items`` to completion with one collector; on a dead worker, say which items were in flight."""
    if backend == "vectorized":  # one batched simulator runs one task: a collector per task
        for task in dict.fromkeys(plan[i].task for i in items):
            part = [i for i in items if plan[i].task == task]
            board = _claim_board(config, out, part)
            factory = VectorPlanEnvFactory(
                list(plan), board, task, config.n_exec, min(config.workers, len(part)), config.env_kwargs()
            )
            _drain(make_collector(config, factory, policy, backend), part, assembler, progress, board)
        return
    board = _claim_board(config, out, items)
    factory = PlanEnvFactory(
        list(plan),
        board,
        config.n_exec,
        config.env_kwargs(),
        reference_fraction=config.reference_fraction,
        drawn_window=config.drawn_window,
        stop_at_drawn=config.stop_at_drawn,
        variable_length=config.replans,
        latency_steps=config.latency_steps,
        concurrent=config.concurrent,
        video_dir=str(out / "videos") if config.video else None,
        video_fps=config.video_rate(plan.suite),
    )
    _drain(make_collector(config, factory, policy, backend), items, assembler, progress, board)


def _drain(collector, items: list[int], assembler: EpisodeAssembler, progress: _Progress, board) -> None:
    """File the collector's batches until every one of ``items`` is committed, then shut it down."""
    target = assembler.done + len(items)
    try:
        idle_batches = 0
        for batch in _batches(collector):
            real = real_count(batch)
            if progress.first_batch_at is None:
                progress.first_batch_at = time.perf_counter()
            else:
                progress.rows_after_first += real
            committed = assembler.add(batch)
            progress.last_batch_at = time.perf_counter()
            progress.rows += real
            idle_batches = 0 if committed or real else idle_batches + 1
            # decisions as they happen (of running episodes too): a long first episode still shows progress
            rate = progress.rows / max(time.perf_counter() - progress.t0, 1e-9)
            progress.bar.set_postfix(
                success=f"{assembler.successes}/{assembler.done}",
                decisions=progress.rows,
                decisions_per_s=f"{rate:.1f}",
                refresh=False,
            )
            if committed:
                progress.bar.update(committed)
            elif progress.last_batch_at - progress.refreshed_at > PROGRESS_REFRESH_S:  # between episode ends
                progress.bar.refresh()
                progress.refreshed_at = progress.last_batch_at
            if assembler.done >= target:
                return
            if idle_batches > STALL_BATCHES:  # every env idles but episodes are missing
                missing = sorted(set(items) - assembler.buffer.committed())
                raise EnvError(
                    f"{len(missing)} claimed episodes never finished (first: {missing[:5]}); "
                    "rerun the same command to resume"
                )
    except WorkerLost as err:
        err.in_flight = board.claimed() - assembler.buffer.committed()
        raise
    finally:
        collector.shutdown()


def collect(
    plan: RunPlan,
    out: str | Path,
    policy=None,
    config: CollectConfig | None = None,
    *,
    policy_factory=None,
    progress: bool = True,
) -> dict:
    """Run every plan item not yet in ``out`` (resuming), and return a short summary.

    ``policy``: a TensorDict module (optionally followed by JCAC) for backends that run it
    here; ``policy_factory``: a picklable callable that builds one, for backends that run
    it in worker processes. Give either or both; the backend (see
    :mod:`fabrivla_rl.collectors.backends`) takes what it needs.

    Resuming first verifies every committed episode against its commit digest; corrupt
    ones are moved aside and rerun (``summary["corrupt"]``).

    A worker process that dies (a hard simulator crash) takes the collector down with it;
    the episodes that were in flight become suspects and are rerun one at a time in a
    single worker process: an innocent one completes, the culprit kills that worker again
    and is stored as a failed episode with the error. Then the run goes on. (With
    ``workers=1`` the env runs in this process, so a hard crash ends the run; rerun to
    resume.)

    Examples:
        >>> plan = build_plan("mt50", ["reach-v3"], 2)
        >>> collect(plan, "runs/demo", NoisyExpertPolicy("mt50", 5), CollectConfig(workers=2))["ran"]
        2
    """
    check_plan(plan)
    suite = get_suite(plan.suite)
    config = (config or CollectConfig()).for_suite(suite)
    if config.latency_steps:
        _check_latency_conditions(plan)
    if config.layout == "vectorized":
        check_vectorized(plan, config)
    source = PolicySource(*config.policy_source(policy, policy_factory))
    out = Path(out)
    if not (out / "run.json").exists():
        check_env_settings(plan, config)  # a new run: bad cameras, sizes or horizons refused before it exists
    RunBuffer(out).check_resumable(config.identity(), plan)  # an existing one: refused without touching it
    with exclusive_writer(out):  # one writer per run directory (a second one is refused, naming this one)
        return _collect(plan, out, config, source, suite, progress)


def check_env_settings(plan: RunPlan, config: CollectConfig) -> None:
    """Build and close the first item's env with the run's settings, so that what only the
    simulator knows (its cameras, its longest episode) is refused before anything is written."""
    if config.layout == "vectorized":  # a batched GPU simulator is built once, per task, later
        return
    from fabrivla_rl.envs.conditions import condition_transforms
    from fabrivla_rl.envs.factory import make_decision_env

    item = plan[0]
    control, decision = condition_transforms(item.condition)
    env = make_decision_env(
        plan.suite,
        item.task,
        n_exec=config.n_exec,
        control_transforms=control,
        decision_transforms=decision,
        **config.env_kwargs(),
    )
    env.close()


def _collect(plan: RunPlan, out: Path, config: CollectConfig, source, suite, progress: bool) -> dict:
    buffer = RunBuffer(out)
    buffer.init(config.identity(), plan, list(suite.tasks))
    corrupt = buffer.verify()
    committed = buffer.committed()
    pending = [it.item for it in plan if it.item not in committed]
    summary = {
        "planned": len(plan),
        "already_done": len(plan) - len(pending),
        "ran": 0,
        "seconds": 0.0,
        "corrupt": corrupt,
    }
    if not pending:
        return summary
    started_ray = config.backend == "ray" and start_ray(config)
    assembler = EpisodeAssembler(plan, buffer, config, out)
    track = _Progress(tqdm(total=len(pending), desc="episodes", unit="ep", disable=not progress), time.perf_counter())
    threads = thread_budget(config)  # in force for the run, then restored (TorchRL's collectors change it)
    (out / THREADS_RECORD).write_text(json.dumps(threads.record(), indent=2))
    with applied(threads):
        suspects: list[int] = []
        try:
            while True:
                committed = buffer.committed()  # one directory listing per attempt
                todo = [i for i in pending if i not in committed]
                if not todo:
                    break
                suspects = [i for i in suspects if i not in committed]
                isolate = suspects[:1]
                attempt = replace(config, backend="local", workers=1) if isolate else config
                backend = "isolated" if isolate else choose_backend(config)
                try:
                    _run_attempt(isolate or todo, attempt, plan, out, assembler, track, source, backend)
                except WorkerLost as err:
                    assembler.parts.clear()
                    if isolate:
                        assembler.commit_lost(isolate[0], f"worker process died while running this episode ({err})")
                        track.bar.update(1)
                    elif err.in_flight and config.workers > 1:
                        suspects += sorted(err.in_flight - set(suspects))
                    else:
                        raise EnvError(
                            f"collection stopped: a worker died ({err}); complete episodes are kept — "
                            "rerun the same command to resume"
                        ) from err
        finally:
            track.bar.close()
            if started_ray:
                stop_ray()
    end = time.perf_counter()
    first = track.first_batch_at or end
    summary.update(
        ran=assembler.done,
        successes=assembler.successes,
        decisions=assembler.decisions,
        seconds=end - track.t0,
        startup_s=first - track.t0,
        threads=threads.record(),
    )
    summary["decisions_per_s"] = summary["decisions"] / max(summary["seconds"], 1e-9)
    # steady state: from the first batch to the last, without start-up and worker shutdown
    last = track.last_batch_at or end
    summary["steady_decisions_per_s"] = track.rows_after_first / max(last - first, 1e-9)
    return summary


__all__ = ["CollectConfig", "collect"]
