"""The main job end to end, at small scale: ``fabrivla-rl demo``.

scripted-expert demonstrations (disjoint seed splits) -> a FabriVLA policy (the committed
reference policy, or ``--train``: a short one trained on those demonstrations) -> its
held-out prefix error -> expert-state decisions -> the JCAC scale head (frozen design) ->
split-conformal calibration at α -> closed-loop episodes in parallel workers with policy +
JCAC in the loop, clean and under one stacked perturbation (a declared stress study) ->
``OUT/report/report.md`` beside the paper's figures.

Every stage writes what the individual command writes (``collect-demos``, ``train``,
``jcac-design``, ``jcac-study``, ``study stress``) under ``OUT`` and is skipped when its
output is complete, so a killed demo resumes where it stopped and every output is reusable.

Examples:
    >>> report = run_demo(DemoRequest(out="runs/demo"))      # ~9 min on a 2-core CPU
    >>> report["closed_loop"]["nominal"]["successes"]
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from fabrivla_rl.artifacts import REFERENCE_POLICY, resolve
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.options import setting

#: The closed-loop perturbation of the default demo: two stacked conditions of the stress study, mild
#: enough that some episodes still succeed (brightness@0.6 failed every episode of the first reference policy).
DEFAULT_PERTURBATION = "state-noise@0.05+displace@15:0.05:0.0"
#: MT10 tasks on which the reference policy both succeeds and fails (its reach fails: a few-pixel goal;
#: pick-place, 0 / 20 in the 80-episode run of reference v3, only ran the horizon out).
DEFAULT_TASKS = "push-v3,window-open-v3,door-open-v3"
#: The demo's closed-loop horizon (control steps): every success of reference v3's 80 demo episodes
#: (clean and perturbed) came by step 151, so episodes past 200 only measure a failure more slowly.
DEFAULT_MAX_STEPS = 200
#: The head candidates of the demo's design stage (the study's full grid is 16 candidates).
DEMO_GRID = {
    "transformer": {"standardize": [False], "sigma_min": [1e-2], "width": [128]},
    "mlp": {"standardize": [False], "sigma_min": [1e-2], "mlp_hidden": [256]},
}


@dataclass
class DemoRequest:
    """What the demo runs; every field is also a ``fabrivla-rl demo`` option (:mod:`fabrivla_rl.options`).

    Examples:
        >>> DemoRequest(out="runs/demo", episodes=4).workers
        2
    """

    out: str = field(default="runs/demo", metadata=setting("demo directory (created, or resumed)"))
    tasks: str = field(default=DEFAULT_TASKS, metadata=setting("MT50 tasks"))
    train: bool = field(
        default=False,
        metadata=setting("train a short policy on the demonstrations instead of using the committed reference policy"),
    )
    policy: str = field(default=REFERENCE_POLICY, metadata=setting("the checkpoint to use without --train"))
    config: str = field(default="small", metadata=setting("with --train: paper, small or tiny"))
    train_steps: int = field(default=1500, metadata=setting("with --train: optimiser steps"))
    demo_episodes: int = field(default=10, metadata=setting("train-split demonstrations per task (with --train)"))
    heldout_episodes: int = field(default=2, metadata=setting("dev-split demonstrations per task: the held-out error"))
    scale_fit: int = field(default=30, metadata=setting("expert-state decisions per task for the scale head"))
    dev: int = field(default=10, metadata=setting("expert-state decisions per task for the head design"))
    calibration: int = field(default=30, metadata=setting("expert-state decisions per task for the calibration"))
    test: int = field(default=15, metadata=setting("expert-state decisions per task for the coverage test"))
    alpha: float = field(default=0.1, metadata=setting("target miscoverage"))
    episodes: int = field(default=4, metadata=setting("closed-loop episodes per task and condition"))
    max_steps: int = field(default=DEFAULT_MAX_STEPS, metadata=setting("closed-loop episode horizon in control steps"))
    perturbation: str = field(
        default=DEFAULT_PERTURBATION, metadata=setting("the stacked perturbation of the closed loop")
    )
    image_size: int = field(default=112, metadata=setting("camera frame size"))
    workers: int = field(default=2, metadata=setting("parallel worker processes"))

    def __post_init__(self):
        from fabrivla_rl.envs.conditions import check_condition

        check_condition(self.perturbation)
        if self.perturbation == "nominal":
            raise ConfigurationError(
                "perturbation must be a perturbation (e.g. brightness@0.6), not 'nominal'", settings=("perturbation",)
            )
        for name in (
            "demo_episodes",
            "heldout_episodes",
            "scale_fit",
            "dev",
            "calibration",
            "test",
            "episodes",
            "max_steps",
        ):
            if getattr(self, name) < 1:
                raise ConfigurationError(f"{name} must be >= 1", settings=(name,))
        from fabrivla_rl.policies.jcac.conformal import min_calibration_size

        least = min_calibration_size(self.alpha)
        if min(self.dev, self.calibration) < least:
            raise ConfigurationError(
                f"dev and calibration need at least {least} decisions per task at alpha="
                f"{self.alpha} (a conformal quantile of fewer is infinite)",
                settings=("dev", "calibration"),
            )
        if not self.train and not Path(resolve(self.policy), "config.json").exists():
            raise ConfigurationError(
                f"{self.policy} is not a policy checkpoint (give one with policy, or set train to have one trained)",
                settings=("policy", "train"),
            )

    def paths(self) -> dict[str, Path]:
        out = Path(self.out)
        return {
            "demos": out / "demos",
            "policy_run": out / "policy",
            "jcac": out / "jcac",
            "decisions": out / "decisions",
            "closed_loop": out / "closed_loop",
            "report": out / "report",
        }


class Stages:
    """Numbered stage headers with elapsed time, and the remaining stages' rough estimate."""

    def __init__(self, names: list[tuple[str, float]], say):
        self.names, self.say, self.t0, self.i = names, say, time.perf_counter(), 0

    def next(self, skipped: bool = False) -> None:
        name, _ = self.names[self.i]
        left = sum(s for _, s in self.names[self.i :])
        self.i += 1
        elapsed = time.perf_counter() - self.t0
        note = "done already, skipped" if skipped else f"about {left / 60:.0f} min left in all"
        self.say(f"[{self.i}/{len(self.names)}] {name} ({elapsed / 60:.1f} min in; {note})")


def run_demo(request: DemoRequest, *, progress: bool = True, say=print) -> dict:
    """Run (or resume) every stage; return the report written to ``OUT/report/report.json``."""
    from fabrivla_rl.envs.suite import get_suite

    p = request.paths()
    tasks = get_suite("mt50").resolve_tasks(request.tasks)
    n = len(tasks)
    # rough costs on a 2-core CPU (s), measured on the default demo
    decisions = n * (request.scale_fit + request.dev + request.calibration + request.test)
    stages = Stages(
        [
            (
                "scripted-expert demonstrations",
                3 * n * (request.heldout_episodes + request.train * request.demo_episodes),
            ),
            (
                "policy" + (" training" if request.train else ": the reference policy"),
                (0.15 * request.train_steps if request.train else 0) + 10,
            ),
            # about 2.2 expert-state decisions a second with two workers, then the head fits
            ("JCAC: expert-state decisions, scale head, calibration", 0.45 * decisions + 40),
            # about 2.5 closed-loop decisions a second; an episode runs about 60 % of its horizon on average
            ("closed loop, clean and perturbed", 2 * n * request.episodes * 0.6 * request.max_steps / 5 / 2.5 + 20),
            ("report", 5),
        ],
        say,
    )
    Path(request.out).mkdir(parents=True, exist_ok=True)
    record = Path(request.out) / "demo.json"
    if record.exists():
        before = json.loads(record.read_text())
        changed = sorted(k for k, v in asdict(request).items() if before.get(k) != v)
        if changed:
            raise ConfigurationError(
                f"{request.out} holds a demo run with other settings ({', '.join(changed)}); "
                "resume it with the same ones, or pass --fresh or another --out"
            )
    record.write_text(json.dumps(asdict(request), indent=2))
    t0 = time.perf_counter()

    stages.next(skipped=_demos_done(p, request))
    _demos(request, tasks, p, progress)
    done = (p["policy_run"] / "train.json").exists()
    stages.next(skipped=done)
    policy = _policy(request, tasks, p, progress, say)
    done = (p["jcac"] / "calibration_report.json").exists()
    stages.next(skipped=done)
    _jcac(request, policy, p, progress, say)
    stages.next()
    stress = _closed_loop(request, policy, p, progress, say)
    stages.next()
    from fabrivla_rl.studies.demo import demo_report

    report = demo_report(request, policy, p, stress, seconds=time.perf_counter() - t0)
    say(f"demo done in {(time.perf_counter() - t0) / 60:.1f} min; report in {p['report'] / 'report.md'}")
    return report


def _demos_done(p, request) -> bool:
    return (p["demos"] / "dev" / "summary.json").exists() and (
        not request.train or (p["demos"] / "train" / "summary.json").exists()
    )


def _demos(request: DemoRequest, tasks: list[str], p, progress: bool) -> None:
    from fabrivla_rl.collectors.demos import DemoConfig, collect_demos

    splits = [("dev", request.heldout_episodes)] + ([("train", request.demo_episodes)] if request.train else [])
    for split, episodes in splits:
        collect_demos(
            DemoConfig(
                tasks=tuple(tasks),
                split=split,
                episodes=episodes,
                image_size=request.image_size,
                image_stride=2,
                workers=request.workers,
            ),
            p["demos"] / split,
            progress=progress,
        )


def _policy(request: DemoRequest, tasks, p, progress: bool, say) -> str:
    """The checkpoint the demo runs: trained into OUT/policy (``train``) or the reference; its held-out check."""
    from fabrivla_rl.pipelines.training import TrainRequest, train_policy
    from fabrivla_rl.policies.fabrivla.train import recipe

    run = p["policy_run"]
    if request.train:
        if not (run / "train.json").exists():
            cfg = recipe(
                request.config, steps=request.train_steps, lr=1e-3, checkpoint_every=max(1, request.train_steps // 4)
            )
            train_policy(
                TrainRequest(
                    data=str(p["demos"] / "train"),
                    out=str(run),
                    config=request.config,
                    heldout=str(p["demos"] / "dev"),
                    train=cfg,
                    resume=(run / "checkpoint").exists(),
                ),
                progress=progress,
                say=say,
            )
        return str(run / "checkpoint")
    if not (run / "train.json").exists():  # the reference policy's held-out check on this demo's demonstrations
        from fabrivla_rl.data import DemoDataset
        from fabrivla_rl.policies.device import default_device
        from fabrivla_rl.policies.fabrivla import load_policy
        from fabrivla_rl.policies.fabrivla.data import build_samples
        from fabrivla_rl.policies.fabrivla.evaluation import policy_prefix_error
        from fabrivla_rl.policies.fabrivla.tokenizer import load_tokenizer

        checkpoint = resolve(request.policy)
        model = load_policy(checkpoint).to(default_device())
        cfg = model.config
        test = build_samples(DemoDataset(p["demos"] / "dev"), cfg.head.horizon, cfg.cameras, cfg.state_dim)
        run.mkdir(parents=True, exist_ok=True)
        record = {
            "policy": request.policy,
            "heldout_prefix_mae_policy": policy_prefix_error(model, load_tokenizer(checkpoint / "tokenizer"), test),
            "heldout_samples": len(test),
        }
        reference = checkpoint.parent / "train.json"
        if reference.exists():
            record["trained"] = {k: v for k, v in json.loads(reference.read_text()).items() if not isinstance(v, dict)}
        (run / "train.json").write_text(json.dumps(record, indent=2))
        say(f"held-out executed-prefix MAE of {request.policy}: {record['heldout_prefix_mae_policy']:.4f}")
    return request.policy


def _jcac(request: DemoRequest, policy: str, p, progress: bool, say) -> None:
    from fabrivla_rl.pipelines.jcac_study import DESIGN_FILE, design_heads, run_study

    per_task = {
        "scale_fit": request.scale_fit,
        "dev": request.dev,
        "calibration": request.calibration,
        "test": request.test,
    }
    if not (p["jcac"] / DESIGN_FILE).exists():
        design_heads(
            policy,
            p["jcac"],
            p["decisions"],
            tasks=request.tasks,
            per_task=per_task,
            alpha=request.alpha,
            image_size=request.image_size,
            workers=request.workers,
            grid=DEMO_GRID,
            progress=progress,
            say=say,
        )
    if not (p["jcac"] / "calibration_report.json").exists():
        run_study(
            policy, p["jcac"], p["decisions"], per_task=per_task, workers=request.workers, progress=progress, say=say
        )


def _closed_loop(request: DemoRequest, policy: str, p, progress: bool, say) -> dict:
    from fabrivla_rl.pipelines.stress import StressPlan, run_stress

    plan = StressPlan(
        out=str(p["closed_loop"]),
        policy=policy,
        jcac=str(p["jcac"] / "calibration_transformer.json"),
        tasks=request.tasks,
        episodes=request.episodes,
        conditions=("nominal", request.perturbation),
        image_size=request.image_size,
        coverage_episodes=min(request.test, 10),
        max_episode_steps=request.max_steps,
        workers=request.workers,
        description="fabrivla-rl demo: clean and one stacked perturbation",
    )
    return run_stress(plan, progress=progress, say=say)


def clear(out: str | Path) -> None:
    """Remove a demo's outputs (``--fresh``)."""
    shutil.rmtree(out, ignore_errors=True)
