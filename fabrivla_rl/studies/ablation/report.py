"""Report of the component ablation (§5.4): held-out prefix error and closed-loop success, paired.

Per variant: the held-out executed-prefix error (env units; the same samples and sampling
noise for every variant), closed-loop success on the same episodes, and each block's
trained gate λ. Against ``full``: the paired difference of both with a 95% bootstrap CI
(:mod:`fabrivla_rl.analysis.paired`) and McNemar's exact test on the discordant episodes.
A gate that stayed near 0 makes ``full`` and ``no_gated_sa`` nearly the same function; the
report says so rather than reading a difference into noise.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fabrivla_rl.analysis.paired import paired_difference, paired_outcomes
from fabrivla_rl.data.tables import write_tables

#: §5.4 of the paper: MT50 average success (mean of four tiers) at 80k steps, 500 initial conditions.
PAPER = {
    "steps": 80_000,
    "episodes": 500,
    "average_success": {"full": 0.815, "no_gated_sa": 0.762, "no_fusion": 0.779},
    "hard": {"full": 0.750, "no_gated_sa": 0.667},
    "very_hard": {"full": 0.780, "no_gated_sa": 0.680},
}
#: Below this, |λ| leaves the self-attention path too weak to tell the two models apart.
GATE_NEAR_ZERO = 0.05


def _measure(plan, variant: str, seed: int) -> dict:
    from fabrivla_rl.data import DemoDataset, RunBuffer
    from fabrivla_rl.policies.device import default_device
    from fabrivla_rl.policies.fabrivla import load_policy
    from fabrivla_rl.policies.fabrivla.data import build_samples
    from fabrivla_rl.policies.fabrivla.evaluation import policy_prefix_errors
    from fabrivla_rl.policies.fabrivla.tokenizer import load_tokenizer

    run = plan.run_dir(variant, seed)
    ckpt = run / "checkpoint"
    model = load_policy(ckpt).to(default_device())
    cfg = model.config
    samples = build_samples(DemoDataset(plan.heldout), cfg.head.horizon, cfg.cameras, cfg.state_dim)
    errors, weights = policy_prefix_errors(model, load_tokenizer(ckpt / "tokenizer"), samples, seed=0)
    gates = [float(b.gate.detach()) for b in model.head.blocks if b.has_self_attention]
    record = json.loads((run / "train.json").read_text())
    episodes = {}
    if (run / "closed_loop").exists():
        episodes = {(r.task, r.seed): bool(r.success) for r in RunBuffer(run / "closed_loop").episode_rows()}
    return {
        "errors": errors.numpy(),
        "weights": weights.numpy(),
        "gates": gates,
        "episodes": episodes,
        "parameters": sum(p.numel() for p in model.parameters()),
        "seconds": record["seconds"],
        "final_loss": record["final_loss_mean_last_50"],
    }


def ablation_report(plan) -> dict:
    """Write ``ablation_report.json``, ``.md`` and ``.png`` into ``plan.out``; return the report."""
    out = Path(plan.out)
    m = {(v, s): _measure(plan, v, s) for v in plan.variants for s in plan.seeds}
    variants = {}
    for v in plan.variants:
        runs = [m[v, s] for s in plan.seeds]
        errors = np.concatenate([r["errors"] for r in runs])
        weights = np.concatenate([r["weights"] for r in runs])
        outcomes = [ok for r in runs for ok in r["episodes"].values()]
        gates = [r["gates"] for r in runs]
        variants[v] = {
            "heldout_prefix_mae": float((errors * weights).sum() / weights.sum()),
            "successes": int(sum(outcomes)),
            "episodes": len(outcomes),
            "success_rate": float(np.mean(outcomes)) if outcomes else None,
            "gates": gates,
            "max_abs_gate": max((abs(g) for gs in gates for g in gs), default=None),
            "parameters": runs[0]["parameters"],
            "train_seconds": [r["seconds"] for r in runs],
            "final_loss": [r["final_loss"] for r in runs],
        }
    comparisons = {}
    for v in plan.variants:
        if v == "full":
            continue
        a = np.concatenate([m["full", s]["errors"] for s in plan.seeds])
        b = np.concatenate([m[v, s]["errors"] for s in plan.seeds])
        w = np.concatenate(
            [m["full", s]["weights"] for s in plan.seeds]
        )  # valid elements: the same sample, the same count
        pairs = [
            (m["full", s]["episodes"][k], m[v, s]["episodes"][k])
            for s in plan.seeds
            for k in m["full", s]["episodes"]
            if k in m[v, s]["episodes"]
        ]
        comparisons[v] = {
            "heldout_prefix_mae": paired_difference(a, b, weights=w, n_boot=plan.n_boot, seed=plan.seed),
            "success": paired_outcomes([p[0] for p in pairs], [p[1] for p in pairs], n_boot=plan.n_boot, seed=plan.seed)
            if pairs
            else None,
        }
    full_gate = variants["full"]["max_abs_gate"]
    notes = []
    if "no_gated_sa" in variants and full_gate is not None and full_gate < GATE_NEAR_ZERO:
        notes.append(
            f"the full model's gates stayed near 0 (max |λ| = {full_gate:.4f} < {GATE_NEAR_ZERO}): its "
            "self-attention path barely contributes, so 'full' and 'no_gated_sa' are nearly the same model "
            "and their difference here is mostly training noise, not the component"
        )
    report = {
        "study": "ablation",
        "plan": plan.to_dict(),
        "variants": variants,
        "vs_full": comparisons,
        "notes": notes,
        "paper": PAPER,
    }
    (out / "ablation_report.json").write_text(json.dumps(report, indent=2))
    # the compact tables it is computed from, beside it; named runs__<variant>-seed<k>__closed_loop wherever
    # the plan trains its variants (its own folder, or runs/ for a committed study: checkpoints stay out of git)
    runs = Path(plan.runs) if plan.runs else out / "runs"
    if runs.exists():
        write_tables(runs, out / "tables", prefix="runs__")
    (out / "ablation_report.md").write_text(to_markdown(report))
    plot(report, out / "ablation_report.png")
    return report


def _ci(d: dict | None, fmt: str) -> str:
    if not d or d.get("mean") is None:
        return "—"
    ci = d.get("ci95")
    return format(d["mean"], fmt) + (f" ({format(ci[0], fmt)} to {format(ci[1], fmt)})" if ci else "")


def to_markdown(r: dict) -> str:
    p = r["plan"]
    lines = [
        "## Component ablation (§5.4): gated self-attention and shallow fusion",
        "",
        f"FabriVLA `{p['config']}`, trained on `{p['data']}` with seeds {p['seeds']} "
        f"({p['steps'] or 'recipe'} steps each); held-out samples from `{p['heldout']}`; closed loop: "
        f"{p['eval_episodes']} episode(s) per task. **A different model, scale and training length from the paper's** "
        f"(MT50, {r['paper']['steps']:,} steps on GPUs, {r['paper']['episodes']} initial conditions).",
        "",
        "| variant | parameters | held-out prefix MAE | closed-loop success | gates λ (per block, per seed) | paper (MT50 avg) |",
        "|---|---|---|---|---|---|",
    ]
    for v, row in r["variants"].items():
        rate = f"{row['successes']}/{row['episodes']}" if row["episodes"] else "—"
        gates = "; ".join(", ".join(f"{g:+.3f}" for g in gs) for gs in row["gates"]) or "— (no gates)"
        paper = r["paper"]["average_success"].get(v)
        lines.append(
            f"| {v} | {row['parameters']:,} | {row['heldout_prefix_mae']:.4f} | {rate} | {gates} | "
            f"{'—' if paper is None else f'{paper:.1%}'} |"
        )
    lines += [
        "",
        "Paired differences against `full` (variant − full; 95% paired bootstrap CI):",
        "",
        "| variant | Δ held-out prefix MAE | Δ success | discordant episodes (full only / variant only) | McNemar p |",
        "|---|---|---|---|---|",
    ]
    for v, c in r["vs_full"].items():
        s = c["success"]
        disc = f"{s['discordant']['only_a']} / {s['discordant']['only_b']}" if s else "—"
        lines.append(
            f"| {v} | {_ci(c['heldout_prefix_mae'], '+.4f')} | {_ci(s, '+.3f')} | {disc} | "
            f"{'—' if not s else format(s['mcnemar_p'], '.3f')} |"
        )
    lines += [""] + [f"- Note: {n}." for n in r["notes"]]
    return "\n".join(lines) + "\n"


def plot(r: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(r["variants"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    ax = axes[0]
    maes = [r["variants"][v]["heldout_prefix_mae"] for v in names]
    ax.bar(names, maes, color=[f"C{i}" for i in range(len(names))])
    for i, v in enumerate(names):
        c = r["vs_full"].get(v, {}).get("heldout_prefix_mae")
        if c and c.get("ci95"):
            base = r["variants"]["full"]["heldout_prefix_mae"]
            ax.errorbar(
                i, base + c["mean"], yerr=[[c["mean"] - c["ci95"][0]], [c["ci95"][1] - c["mean"]]], color="k", capsize=4
            )
    ax.set(ylabel="held-out executed-prefix MAE (env units)", title="Held-out error (bars: paired 95% CI vs full)")
    ax = axes[1]
    for i, v in enumerate(names):
        for gs in r["variants"][v]["gates"]:
            if gs:
                ax.plot(range(1, len(gs) + 1), gs, marker="o", color=f"C{i}", label=v)
    ax.axhspan(-GATE_NEAR_ZERO, GATE_NEAR_ZERO, color="0.9", label=f"|λ| < {GATE_NEAR_ZERO}")
    blocks = max((len(gs) for v in names for gs in r["variants"][v]["gates"]), default=0)
    ax.set(xlabel="head block", ylabel="trained gate λ", title="Self-attention gates", xticks=range(1, blocks + 1))
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(dict(zip(labels, handles)).values(), dict(zip(labels, handles)).keys(), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
