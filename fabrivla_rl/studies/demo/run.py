"""The main job end to end, at small scale: ``fabrivla-rl demo``.

scripted-expert demonstrations (disjoint seed splits) -> a FabriVLA policy (the committed
reference policy, or ``--train``: a short one trained on those demonstrations) -> its
held-out prefix error -> expert-state decisions -> the JCAC scale head (frozen design) ->
split-conformal calibration at α -> closed-loop episodes in parallel workers with policy +
JCAC in the loop, clean and under one stacked perturbation (a declared stress study) ->
on-policy JCAC at demo size (clean episodes stopped at a seeded decision, expert references
by simulator cloning: calibration and a held-out test) -> ``OUT/report/report.md`` beside
the paper's figures and ``OUT/report/review.html``, ranked by the task-comparable risk.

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
from dataclasses import asdict
from pathlib import Path

from fabrivla_rl.artifacts import resolve
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.studies.demo.plan import DEMO_GRID, DemoRequest


class Stages:
    """Numbered stage headers with elapsed time, the remaining stages' rough estimate, and each
    stage's measured time, kept in ``record`` across resumed runs: a stage keeps its longest run (a
    resumed stage that finds its work done takes seconds), so the report states what the whole
    demo cost, not only this invocation.

    Examples:
        >>> stages = Stages([("demonstrations", 20.0), ("report", 5.0)], print, record=Path("t.json"))  # doctest: +SKIP
        >>> stages.next()  # doctest: +SKIP
        [1/2] demonstrations (0.0 min in; about 0 min left in all)
        >>> stages.next(); stages.finish()  # doctest: +SKIP
        {'demonstrations': 0.4, 'report': 0.0}
    """

    def __init__(self, names: list[tuple[str, float]], say, record: Path | None = None):
        self.names, self.say, self.t0, self.i = names, say, time.perf_counter(), 0
        self.record, self.current = record, None
        self.times: dict[str, float] = {}

    def next(self, skipped: bool = False) -> None:
        self._close()
        name, _ = self.names[self.i]
        left = sum(s for _, s in self.names[self.i :])
        self.i += 1
        elapsed = time.perf_counter() - self.t0
        note = "done already, skipped" if skipped else f"about {left / 60:.0f} min left in all"
        self.say(f"[{self.i}/{len(self.names)}] {name} ({elapsed / 60:.1f} min in; {note})")
        self.current = (name, time.perf_counter())

    def finish(self) -> dict[str, float]:
        """Close the last stage; ``{stage: seconds}`` of every stage, as last run."""
        self._close()
        return dict(self.times)

    def _close(self) -> None:
        if self.record is not None and not self.times and self.record.exists():
            self.times = json.loads(self.record.read_text())
        if self.current is None:
            return
        name, started = self.current
        self.current = None
        self.times[name] = max(self.times.get(name, 0.0), time.perf_counter() - started)
        if self.record is not None:
            from fabrivla_rl.data.atomic import atomic_write_bytes

            atomic_write_bytes(self.record, json.dumps(self.times, indent=2).encode())


def run_demo(request: DemoRequest, *, progress: bool = True, say=print) -> dict:
    """Run (or resume) every stage; return the report written to ``OUT/report/report.json``."""
    from fabrivla_rl.envs.suite import get_suite

    p = request.paths()
    tasks = get_suite("mt50").resolve_tasks(request.tasks)
    n = len(tasks)
    # rough costs on a 2-core CPU (s), measured on the default demo from a fresh clone (2026-12-24:
    # 15, 7, 64, 114, 46, 50 and 5 s for the seven stages)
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
            # about 5 expert-state decisions a second with two workers, then the head fits
            ("JCAC: expert-state decisions, scale head, calibration", 0.2 * decisions + 15),
            # about 5.5 closed-loop decisions a second; an episode runs about 60 % of its horizon on average
            ("closed loop, clean and perturbed", 2 * n * request.episodes * 0.6 * request.max_steps / 5 / 5.5 + 10),
            # about 5 decisions a second; an episode stopped at D ~ U{0..K-1} makes about K / 2 + 1
            ("on-policy JCAC", 2 * n * request.on_policy_episodes * (request.on_policy_window / 2 + 1) / 5 + 5),
            # one episode alone, every control step rendered: about 12 s each
            ("videos: the top- and bottom-ranked episodes, replayed by seed", 12 * 2 * request.videos + 2),
            ("report", 5),
        ],
        say,
        record=p["stage_times"],
    )
    from fabrivla_rl.data.writer_lock import exclusive_writer

    with exclusive_writer(request.out):  # one writer per demo folder
        return _run_demo(request, p, tasks, stages, progress, say)


def _run_demo(request: DemoRequest, p, tasks, stages, progress: bool, say) -> dict:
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
    on_policy = _on_policy(request, policy, tasks, p, progress, say)
    stages.next(skipped=not request.videos or (p["replays"] / REPLAYS).exists())
    videos = _videos(request, policy, p, on_policy, say)
    stages.next()
    from fabrivla_rl.studies.demo.report import demo_report

    computed = {name: t for name, t in stages.times.items() if name != "report"}  # the report's own seconds: after it
    report = demo_report(request, policy, p, stress, on_policy, videos, stage_seconds=computed)
    stages.finish()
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
    from fabrivla_rl.studies.jcac.run import DESIGN_FILE, design_heads, run_study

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


def _stress_plan(request: DemoRequest, policy: str, p):
    from fabrivla_rl.studies.stress.plan import StressPlan

    return StressPlan(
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


def _closed_loop(request: DemoRequest, policy: str, p, progress: bool, say) -> dict:
    from fabrivla_rl.studies.stress.run import run_stress

    return run_stress(_stress_plan(request, policy, p), progress=progress, say=say)


def _videos(request: DemoRequest, policy: str, p, on_policy: dict, say) -> list[dict]:
    """Replay the ``videos`` highest- and lowest-risk closed-loop episodes (the review page's order) by
    seed with a control-rate video each, checking every replay against the stored episode."""
    from fabrivla_rl.pipelines.replay import replay_with_video
    from fabrivla_rl.policies.loading import load_collection_policy
    from fabrivla_rl.studies.review_page import episode_cards, ranking_calibration

    if not request.videos:
        return []
    record = p["replays"] / REPLAYS
    if record.exists():  # replayed on an earlier run of this demo (its episodes are final)
        return json.loads(record.read_text())
    run_dir = p["closed_loop"] / "run"
    cards = episode_cards(run_dir, ranking_calibration(on_policy["expert"], on_policy["artifact"]))
    k = min(request.videos, len(cards) // 2)
    picks = {c["item"]: rank for rank, c in enumerate(cards, 1) if rank <= k or rank > len(cards) - k}
    loaded = load_collection_policy(policy, jcac=str(p["jcac"] / "calibration_transformer.json"))
    config = _stress_plan(request, policy, p).collect_config()
    replays = replay_with_video(run_dir, list(picks), loaded, config, scratch=p["replays"], say=say)
    faithful = sum(r.matches for r in replays)
    say(f"replayed {len(replays)} ranked episodes with video: {faithful} came out as stored")
    videos = [
        {"item": r.item, "rank": picks[r.item], "matches": r.matches, "success": r.stored["success"]}
        | {"video": None if r.video is None else str(r.video)}
        for r in replays
    ]
    record.write_text(json.dumps(videos, indent=2))
    return videos


REPLAYS = "replays.json"
ON_POLICY_FIRST_EPISODE = 2000  # eval layouts disjoint from the closed loop's (0..episodes-1)


def _on_policy(request: DemoRequest, policy: str, tasks, p, progress: bool, say) -> dict:
    """On-policy calibration and its held-out test in one run (first half of the layouts calibrates).

    Returns the artifact (written to ``OUT/on_policy/calibration_on_policy.json``) and the
    held-out coverage of it and of the expert-state set on the same on-policy decisions.
    """
    from fabrivla_rl.collectors import CollectConfig, build_plan
    from fabrivla_rl.data import RunBuffer
    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.pipelines.collection import run_plan
    from fabrivla_rl.policies.jcac.conformal import Calibration
    from fabrivla_rl.policies.jcac.on_policy import calibrate_on_policy, drawn_rows
    from fabrivla_rl.policies.loading import jcac_head_dir, load_collection_policy

    expert_path = str(p["jcac"] / "calibration_transformer.json")
    expert = Calibration.load(expert_path)
    loaded = load_collection_policy(policy, jcac=expert_path)
    n, window = request.on_policy_episodes, request.on_policy_window
    plan = build_plan("mt50", tasks, 2 * n, splits=("eval",), first_episode=ON_POLICY_FIRST_EPISODE)
    config = CollectConfig(
        image_size=request.image_size,
        workers=request.workers,
        max_episode_steps=request.max_steps,
        drawn_window=window,
        stop_at_drawn=True,
    )
    run_plan(plan, p["on_policy"] / "run", loaded, config, progress=progress, say=say)
    rows = drawn_rows(RunBuffer(p["on_policy"] / "run").decisions(), window)
    calibration_seeds = get_suite("mt50").layouts.split("eval").seed(ON_POLICY_FIRST_EPISODE + n)
    is_calibration = rows["seed"] < calibration_seeds
    calibration, test = rows[is_calibration], rows[~is_calibration]
    suite = get_suite("mt50")
    artifact = calibrate_on_policy(
        calibration,
        expert.alpha,
        tasks=suite.tasks,
        condition="nominal",
        window=window,
        head=str(jcac_head_dir(expert_path, expert)),
        policy_fingerprint=loaded.fingerprint,
        test_rows=test,
    )
    artifact.save(p["on_policy"] / "calibration_on_policy.json")
    scores = test["score"].double()
    coverage = {
        name: {
            "q_hat": art.q_hat,
            "label": art.label(),
            "covered": int((scores <= art.q_hat).sum()),
            "n": len(scores),
            "mean_radius": float(art.q_hat * test["sigma"].double().mean()) if len(test) else None,
        }
        for name, art in (("expert-state", expert), ("on-policy", artifact))
    }
    say(
        f"on-policy q̂ = {artifact.q_hat:.3f} from {artifact.n} decisions (expert-state q̂ = {expert.q_hat:.3f}); "
        f"held-out on-policy coverage {coverage['on-policy']['covered']}/{len(scores)} "
        f"(expert-state set: {coverage['expert-state']['covered']}/{len(scores)})"
    )
    return {"artifact": artifact, "expert": expert, "window": window, "coverage": coverage}


def clear(out: str | Path) -> None:
    """Remove a demo's outputs (``--fresh``)."""
    shutil.rmtree(out, ignore_errors=True)
