"""JCAC at the paper's scale (the ``jcac-design`` and ``jcac-study`` commands).

Two stages, so that nothing about the heads can depend on calibration or test decisions:

1. :func:`design_heads` builds the scale-fit and dev expert-state decisions (one per
   episode, rendering one frame each), selects every head choice on them and freezes the
   result in ``head_design.json`` with its fingerprint;
2. :func:`run_study` loads that design (refusing an edited one), builds the calibration and
   test decisions (their ``decisions.json`` records the design's fingerprint), fits the
   heads with the frozen choices, calibrates once, scores the test split once, and adds
   the context-shift diagnostic.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from fabrivla_rl.collectors.expert_states import ExpertStateBuild, build_expert_state_decisions
from fabrivla_rl.data.atomic import atomic_write_bytes
from fabrivla_rl.errors import ConfigurationError, DataError

#: Episodes (= decisions) per task: with MT10's ten tasks, the paper's 2,000 / 250 / 1,000 / 750.
PER_TASK = {"scale_fit": 200, "dev": 25, "calibration": 100, "test": 75}
DESIGN_FILE = "head_design.json"


def _builds(
    loaded, tasks: list[str], episodes: dict[str, int], image_size: int, condition: str = "nominal"
) -> dict[str, ExpertStateBuild]:
    from fabrivla_rl.envs.rendering import preset_for

    return {
        split: ExpertStateBuild(
            loaded.suite,
            tuple(tasks),
            split,
            n,
            n_exec=loaded.n_exec,
            cameras=tuple(loaded.cameras),
            image_size=image_size,
            render_preset=preset_for(loaded.render_preset),
            condition=condition,
        )
        for split, n in episodes.items()
    }


def _load(policy: str):
    from fabrivla_rl.policies.loading import load_collection_policy

    loaded = load_collection_policy(policy)
    if not loaded.learned:
        raise ConfigurationError("the JCAC study needs a learned policy checkpoint (its context feeds the heads)")
    return loaded


def _base_config(table, n_exec: int):
    from fabrivla_rl.policies.jcac.heads import ScaleHeadConfig

    return ScaleHeadConfig(
        context_dim=table["context"].shape[-1],
        state_dim=table["state"].shape[-1],
        n_exec=n_exec,
        action_dim=table["prefix"].shape[-1],
    )


def design_heads(
    policy: str,
    out,
    decisions,
    *,
    tasks: str = "mt10",
    per_task: dict | None = None,
    alpha: float = 0.1,
    image_size: int = 112,
    workers: int = 2,
    grid: dict | None = None,
    progress: bool = True,
    say=print,
    condition: str = "nominal",
) -> dict:
    """Stage 1: scale-fit and dev decisions, the head choices made on them, ``out/head_design.json``.

    ``condition``: a decision-level condition every expert state is seen under, e.g. the lighting
    mix ``lighting@day|night`` a policy was trained on; the calibration and test decisions of
    :func:`run_study` are built under the same one (the builds recorded in the design name it).

    ``grid``: the candidates per head kind (default :data:`~fabrivla_rl.studies.jcac.head_selection.GRID`).
    """
    from fabrivla_rl.envs.suite import get_suite
    from fabrivla_rl.policies.jcac.conformal import exact_alpha
    from fabrivla_rl.policies.jcac.decisions import as_decisions
    from fabrivla_rl.studies.jcac.head_selection import select_design

    exact_alpha(alpha)
    t0 = time.perf_counter()
    loaded = _load(policy)
    counts = {s: (per_task or PER_TASK)[s] for s in ("scale_fit", "dev")}
    task_list = get_suite(loaded.suite).resolve_tasks(tasks)
    builds = _builds(loaded, task_list, counts, image_size, condition)
    tables = {
        s: build_expert_state_decisions(loaded, b, Path(decisions) / s, workers=workers, progress=progress, say=say)
        for s, b in builds.items()
    }
    base = _base_config(tables["scale_fit"], loaded.n_exec)
    design = select_design(
        as_decisions(tables["scale_fit"]), as_decisions(tables["dev"]), base, alpha, grid=grid, progress=progress
    )
    design.selection["builds"] = {s: b.identity() for s, b in builds.items()}
    design.selection["policy_fingerprint"] = loaded.fingerprint
    design.selection["seconds"] = time.perf_counter() - t0
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    design.save(out / DESIGN_FILE)
    (out / "head_design.md").write_text(design_markdown(design))
    say(
        f"froze the head design {design.fingerprint()} in {out / DESIGN_FILE} "
        f"({time.perf_counter() - t0:.0f} s); calibration and test decisions do not exist yet"
    )
    return json.loads((out / DESIGN_FILE).read_text())


def run_study(
    policy: str,
    out,
    decisions,
    *,
    per_task: dict | None = None,
    workers: int = 2,
    design_from=None,
    progress: bool = True,
    say=print,
) -> dict:
    """Stage 2: calibration and test decisions under the frozen design, Table 2, per-task coverage, context shift.

    ``design_from``: the folder stage 1 wrote its design into, when it is not ``out`` (the design
    is copied into ``out``, so the artifact holds the design it was calibrated under)."""
    from fabrivla_rl.policies.jcac.design import HeadDesign
    from fabrivla_rl.studies.jcac.report import run_calibration_study

    t0 = time.perf_counter()
    out = Path(out)
    if design_from is not None:
        adopt_design(Path(design_from), out)
    if not (out / DESIGN_FILE).exists():
        raise DataError(f"{out / DESIGN_FILE} does not exist: run 'fabrivla-rl jcac-design' first")
    design = HeadDesign.load(out / DESIGN_FILE)
    loaded = _load(policy)
    if design.selection.get("policy_fingerprint") != loaded.fingerprint:
        raise DataError(f"{out / DESIGN_FILE} was selected on another policy's decisions")
    fitted = {s: ExpertStateBuild(**_tuples(b)) for s, b in design.selection["builds"].items()}
    first = next(iter(fitted.values()))
    counts = {s: (per_task or PER_TASK)[s] for s in ("calibration", "test")}
    builds = {**fitted, **_builds(loaded, list(first.tasks), counts, first.image_size, first.condition)}
    tables = {}
    for split, build in builds.items():
        meta = {"head_design": design.fingerprint()} if split in counts else {}
        tables[split] = build_expert_state_decisions(
            loaded, build, Path(decisions) / split, workers=workers, meta=meta, progress=progress, say=say
        )
    from fabrivla_rl.envs.suite import get_suite

    tasks = list(get_suite(loaded.suite).tasks)
    report = run_calibration_study(
        tables,
        design.alpha,
        out,
        _base_config(tables["scale_fit"], loaded.n_exec),
        tasks=tasks,
        policy_fingerprint=loaded.fingerprint,
        design=design,
        progress=progress,
    )
    report["context_shift"] = context_shift_report(tables, tasks, design.alpha, out)
    report["policy"] = str(policy)
    report["seconds"] = {"study": time.perf_counter() - t0, "design": design.selection.get("seconds")}
    (out / "calibration_report.json").write_text(json.dumps(report, indent=2))
    (out / "calibration_report.md").write_text(study_markdown(report))
    say(f"study done in {time.perf_counter() - t0:.0f} s (design stage: {design.selection.get('seconds', 0):.0f} s)")
    return report


def adopt_design(source: Path, out: Path) -> None:
    """Copy stage 1's frozen design from ``source`` into ``out``, unless ``out`` holds the same choices
    already (its file, selection record and times included, is kept); another design there is refused."""
    from fabrivla_rl.policies.jcac.design import HeadDesign

    if not (source / DESIGN_FILE).exists():
        raise DataError(f"{source / DESIGN_FILE} does not exist: run 'fabrivla-rl jcac-design --out {source}' first")
    frozen = HeadDesign.load(source / DESIGN_FILE).fingerprint()
    if (out / DESIGN_FILE).exists():
        if HeadDesign.load(out / DESIGN_FILE).fingerprint() != frozen:
            raise DataError(f"{out / DESIGN_FILE} is another design than {source / DESIGN_FILE}; use a new --out")
        return
    out.mkdir(parents=True, exist_ok=True)
    for name in (DESIGN_FILE, Path(DESIGN_FILE).with_suffix(".md").name):
        if (source / name).exists():
            atomic_write_bytes(out / name, (source / name).read_bytes())


#: The paper's Table 2 (FabriVLA-0.9B on MT50; 1,000 calibration and 750 test decisions), shown beside ours.
PAPER_TABLE2 = {
    "Global radius": {"coverage": "89.33%", "mean_radius": 1.606},
    "JCAC": {"coverage": "88.80% (86.3–90.9)", "mean_radius": 0.480, "corr": 0.901, "tighter": "65.7%", "ratio": 3.3},
}


def study_markdown(report: dict) -> str:
    """Table 2, per-task coverage, the paper's numbers beside them, and the context-shift section."""
    from fabrivla_rl.studies.jcac.report import to_markdown

    g, j = PAPER_TABLE2["Global radius"], PAPER_TABLE2["JCAC"]
    paper = [
        "",
        f"Policy `{report.get('policy')}` ({report['policy_fingerprint']}), head design "
        f"`{report['head_design']}`. **A different model and scale from the paper's**, whose Table 2 (FabriVLA-0.9B "
        f"on MT50, 1,000 calibration and 750 test decisions) reads: global radius coverage {g['coverage']}, mean "
        f"radius {g['mean_radius']}; JCAC coverage {j['coverage']}, mean radius {j['mean_radius']}, correlation "
        f"{j['corr']}, {j['tighter']} tighter than global, global/JCAC {j['ratio']}×.",
    ]
    seconds = report.get("seconds", {})
    if seconds.get("study"):
        paper.append(
            f"\nTime on this machine: design stage {seconds.get('design') or 0:.0f} s, study stage "
            f"{seconds['study']:.0f} s."
        )
    return to_markdown(report) + "\n".join(paper) + "\n" + context_shift_markdown(report["context_shift"])


def context_shift_report(tables: dict, tasks: list[str], alpha: float, out: Path) -> dict:
    """Fit on scale-fit contexts, threshold on calibration, distribution on test (overall and per task)."""
    import numpy as np

    from fabrivla_rl.policies.context_shift import ContextShiftMonitor

    monitor = ContextShiftMonitor(k=5).fit(tables["scale_fit"]["context"])
    threshold = monitor.calibrate(tables["calibration"]["context"], alpha)
    monitor.save(out / "context_shift")
    scores, flags = monitor.flag(tables["test"]["context"])
    test_tasks = np.asarray([tasks[i] for i in tables["test"]["task_index"].tolist()])
    per_task = {
        t: {"mean_score": float(scores[test_tasks == t].mean()), "flagged": float(flags[test_tasks == t].mean())}
        for t in dict.fromkeys(test_tasks.tolist())
    }
    _plot_context_scores(scores, threshold, out / "context_shift.png")
    return {
        "k": monitor.k,
        "alpha": alpha,
        "threshold": threshold,
        "test_flagged": float(flags.mean()),
        "test_score_quantiles": {str(q): float(np.quantile(scores, q)) for q in (0.1, 0.5, 0.9, 0.99)},
        "per_task": per_task,
    }


def context_shift_markdown(cs: dict) -> str:
    q = cs["test_score_quantiles"]
    lines = [
        "",
        f"### Context-shift diagnostic (k = {cs['k']} nearest scale-fit contexts, cosine distance)",
        "",
        f"Threshold (calibration split, α = {cs['alpha']}): **{cs['threshold']:.4f}**. Test decisions above it: "
        f"**{cs['test_flagged']:.1%}** (exchangeable decisions: at most {cs['alpha']:.0%}). Test score quantiles "
        f"10/50/90/99%: {q['0.1']:.4f} / {q['0.5']:.4f} / {q['0.9']:.4f} / {q['0.99']:.4f}.",
        "",
        "| task | mean score | flagged |",
        "|---|---|---|",
    ]
    lines += [f"| {t} | {r['mean_score']:.4f} | {r['flagged']:.1%} |" for t, r in cs["per_task"].items()]
    return "\n".join(lines) + "\n"


def design_markdown(design) -> str:
    sel = design.selection
    lines = [
        f"## Frozen scale-head design `{design.fingerprint()}`",
        "",
        f"Selected on {sel['splits']['scale_fit']} scale-fit and {sel['splits']['dev']} dev decisions only, "
        f"before any calibration or test decision existed. Criterion: {sel['criterion']}. Global radius on "
        f"dev at the same criterion: {sel['global_dev_mean_radius']:.4f}. Fit: {design.fit}.",
        "",
        "| kind | choices | dev mean radius | dev NLL | epochs | chosen |",
        "|---|---|---|---|---|---|",
    ]
    for row in sel["candidates"]:
        choices = {k: v for k, v in row.items() if k not in ("kind", "dev_mean_radius", "dev_nll", "epochs_run")}
        chosen = "**yes**" if all(design.heads[row["kind"]].get(k) == v for k, v in choices.items()) else ""
        lines.append(
            f"| {row['kind']} | {choices} | {row['dev_mean_radius']:.4f} | {row['dev_nll']:.4f} | "
            f"{row['epochs_run']} | {chosen} |"
        )
    return "\n".join(lines) + "\n"


def _plot_context_scores(scores, threshold: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(scores, bins=40, color="tab:blue", alpha=0.8)
    ax.axvline(threshold, color="tab:red", ls="--", label=f"threshold {threshold:.4f}")
    ax.set(
        xlabel="mean cosine distance to 5 nearest scale-fit contexts",
        ylabel="test decisions",
        title="Context-shift score on the test split",
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _tuples(identity: dict) -> dict:
    fields = {k: v for k, v in identity.items() if k != "version"}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
