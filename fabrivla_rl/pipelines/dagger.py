"""DAgger by simulator cloning, for K rounds (the ``dagger`` command).

Round k: the round k−1 policy runs in closed loop on train-split layouts and every state it
visits is labelled with the scripted expert's chunk from there
(:mod:`fabrivla_rl.collectors.dagger`); the policy is then fine-tuned from its own weights
on the demonstrations joined with every round's labels so far; its held-out error by Euler
step count and (optionally) its closed-loop success on dev-split layouts are measured. The
report (``dagger.json`` / ``dagger.md``) has one row per round. Every stage resumes: labels
per episode, training from its checkpoints, evaluations per episode; a finished round is
skipped, so a resume with a larger ``rounds`` adds rounds. On disk::

    <out>/dagger_plan.json           the request (a resume with other settings than ``rounds`` is refused)
    <out>/round_<k>/labels/          the round's labelled closed-loop episodes (train split)
    <out>/round_<k>/policy/          the fine-tuned policy (train.json, checkpoint/)
    <out>/round_<k>/eval/            dev-split closed-loop episodes of the new policy (no labels)
    <out>/dagger.json, dagger.md     the per-round table
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from fabrivla_rl.errors import ConfigurationError, DataError
from fabrivla_rl.options import setting


@dataclass(frozen=True)
class DaggerRequest:
    """K rounds of DAgger from ``policy`` on the demonstrations ``data``.

    Examples:
        >>> run_dagger(DaggerRequest(policy="artifacts/libero_policy/checkpoint", data="runs/libero_demos",
        ...                          out="runs/dagger", rounds=3, episodes=10, steps=1500, heldout="runs/libero_dev"))
    """

    policy: str = field(metadata=setting("the round-0 policy checkpoint"))
    data: str = field(metadata=setting("its demonstration dataset (train split)"))
    out: str = field(metadata=setting("DAgger directory (created, or resumed)"))
    rounds: int = field(default=3, metadata=setting("DAgger rounds"))
    episodes: int = field(default=10, metadata=setting("labelled train-split episodes per task and round"))
    steps: int = field(default=1500, metadata=setting("fine-tuning steps per round"))
    lr: float = field(default=3e-4, metadata=setting("peak learning rate of each fine-tune"))
    batch_size: int = field(default=32, metadata=setting("global batch"))
    heldout: str | None = field(
        default=None, metadata=setting("held-out demonstrations (dev split): prefix error by Euler steps per round")
    )
    eval_episodes: int = field(default=0, metadata=setting("dev-split closed-loop episodes per task and round"))
    tasks: tuple[str, ...] | None = field(default=None, metadata=setting("comma list (default: the demonstrations')"))
    workers: int = field(default=2, metadata=setting("parallel worker processes"))
    seed: int = field(default=0, metadata=setting("seed of the fine-tunes (round k: seed + k)"))
    max_episode_steps: int | None = field(
        default=None, metadata=setting("episode horizon in control steps (default: the suite's)", flag="--max-steps")
    )
    clean_bound: float | None = field(
        default=None,
        metadata=setting("bound the clean output by B from round 1 on (see train --clean-bound)", metavar="B"),
    )

    def __post_init__(self):
        if self.rounds < 1 or self.episodes < 1 or self.steps < 1:
            raise ConfigurationError(
                "rounds, episodes and steps must be >= 1", settings=("rounds", "episodes", "steps")
            )
        if self.eval_episodes < 0:
            raise ConfigurationError("eval_episodes must be >= 0", settings=("eval_episodes",))
        if not Path(self.policy).is_dir():
            raise ConfigurationError(f"policy {self.policy} is not a checkpoint directory", settings=("policy",))

    def identity(self) -> dict:
        d = asdict(self)
        d.pop("workers")
        d["tasks"] = list(self.tasks) if self.tasks else None
        if d["clean_bound"] is None:  # plans written before the option resume unchanged
            d.pop("clean_bound")
        return d


def run_dagger(request: DaggerRequest, *, progress: bool = True, say=print) -> dict:
    """Run (or resume) every round; returns the report also written to ``out/dagger.json``."""
    from fabrivla_rl.collectors.dagger import LabelJob, label_episodes
    from fabrivla_rl.data import DemoDataset
    from fabrivla_rl.pipelines.training import TrainRequest, train_policy
    from fabrivla_rl.policies.fabrivla.train import recipe

    out = Path(request.out)
    out.mkdir(parents=True, exist_ok=True)
    plan = out / "dagger_plan.json"
    if plan.exists() and _without_rounds(json.loads(plan.read_text())) != _without_rounds(request.identity()):
        raise DataError(
            f"{out} holds a DAgger run with other settings; use a new output directory"
        )  # more rounds: resumed
    plan.write_text(json.dumps(request.identity(), indent=2))
    data = DemoDataset(request.data)
    manifest = data.manifest()
    suite, size = data.suite, int(manifest["settings"]["image_size"])
    # rollouts (labelled and dev) run in the demonstrations' scene mix, e.g. their day/night lighting
    scene_mix = tuple((k, tuple(v)) for k, v in sorted(manifest["settings"].get("scene_mix", {}).items()))
    tasks = tuple(request.tasks) if request.tasks else tuple(sorted({r.task for r in data.records() if r.kept}))
    if not tasks:
        raise DataError(f"{request.data} holds no kept demonstrations")
    rows, policy, label_dirs = [], request.policy, []
    for k in range(1, request.rounds + 1):
        here = out / f"round_{k}"
        say(f"DAgger round {k}/{request.rounds}: closed-loop episodes of {policy}, labelled by the expert")
        job = LabelJob(
            policy,
            suite,
            tasks,
            "train",
            request.episodes,
            image_size=size,
            noise_salt=k,
            workers=request.workers,
            max_episode_steps=request.max_episode_steps,
            scene_mix=scene_mix,
        )
        records = label_episodes(job, here / "labels", progress=progress)
        label_dirs.append(str(here / "labels"))
        trained = here / "policy"
        if not (trained / "train.json").exists():
            cfg = recipe(
                "small",
                steps=request.steps,
                lr=request.lr,
                batch_size=request.batch_size,
                seed=request.seed + k,
                warmup_steps=min(100, request.steps // 10),
            )
            resume = (trained / "checkpoint" / "train_state.json").exists()
            train_policy(
                TrainRequest(
                    data=request.data,
                    out=str(trained),
                    tasks=",".join(tasks),
                    heldout=request.heldout,
                    train=cfg,
                    resume=resume,
                    init_from=policy,
                    labels=tuple(label_dirs),
                    clean_bound=request.clean_bound,
                ),
                progress=progress,
                say=say,
            )
        report = json.loads((trained / "train.json").read_text())
        new_policy = str(trained / "checkpoint")
        row = {
            "round": k,
            "labelled_policy": policy,
            "labelled_episodes": len(records),
            "labelled_states": sum(r["decisions"] for r in records),
            "rollout_success": sum(r["success"] for r in records) / len(records),
            "policy": new_policy,
            "samples": report["samples"],
            "train_seconds": report["seconds"],
            "steps_curve": report.get("steps_curve"),
        }
        if request.eval_episodes:
            ev = LabelJob(
                new_policy,
                suite,
                tasks,
                "dev",
                request.eval_episodes,
                image_size=size,
                label=False,
                workers=request.workers,
                max_episode_steps=request.max_episode_steps,
                scene_mix=scene_mix,
            )
            evals = label_episodes(ev, here / "eval", progress=progress)
            row["dev_success"] = sum(r["success"] for r in evals) / len(evals)
            row["dev_episodes"] = len(evals)
        rows.append(row)
        say(_row_line(row))
        policy = new_policy
    result = {"request": request.identity(), "suite": suite, "tasks": list(tasks), "rounds": rows}
    (out / "dagger.json").write_text(json.dumps(result, indent=2))
    (out / "dagger.md").write_text(to_markdown(result))
    return result


def _without_rounds(identity: dict) -> dict:
    """A run's settings but its round count: a resume may add rounds (finished ones are skipped)."""
    return {k: v for k, v in identity.items() if k != "rounds"}


def _n_mae(row: dict, n: str) -> float | None:
    curve = row.get("steps_curve") or {}
    return curve.get(n, {}).get("prefix_mae")


def _row_line(row: dict) -> str:
    mae = _n_mae(row, "50")
    parts = [
        f"round {row['round']}: rollouts of the labelled policy succeeded {row['rollout_success']:.0%} "
        f"({row['labelled_episodes']} train-split episodes, {row['labelled_states']} states labelled)"
    ]
    if mae is not None:
        parts.append(f"held-out MAE at N=50 {mae:.4f}")
    if "dev_success" in row:
        parts.append(f"dev success {row['dev_success']:.0%} of {row['dev_episodes']}")
    return "; ".join(parts)


def to_markdown(result: dict) -> str:
    lines = [
        f"# DAgger by simulator cloning ({result['suite']}: {', '.join(result['tasks'])})",
        "",
        "| round | rollout success of the labelled policy (train split) | states labelled | training samples "
        "| held-out prefix MAE N=5 / 10 / 50 | dev success |",
        "|---|---|---|---|---|---|",
    ]
    for r in result["rounds"]:
        mae = " / ".join("—" if _n_mae(r, n) is None else f"{_n_mae(r, n):.4f}" for n in ("5", "10", "50"))
        dev = f"{r['dev_success']:.0%} of {r['dev_episodes']}" if "dev_success" in r else "—"
        lines.append(
            f"| {r['round']} | {r['rollout_success']:.0%} of {r['labelled_episodes']} | "
            f"{r['labelled_states']} | {r['samples']} | {mae} | {dev} |"
        )
    lines += [
        "",
        "Row k: the round-(k−1) policy's labelled rollouts, then the round-k policy fine-tuned on the "
        "demonstrations plus every round's labels so far, its held-out error and its dev-split success.",
    ]
    return "\n".join(lines) + "\n"


__all__ = ["DaggerRequest", "run_dagger", "to_markdown"]
