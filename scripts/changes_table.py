"""What changed from the previous policies to the current ones: one Markdown table, old -> new, with CIs.

Reads pairs of committed reports (the previous policy's study, the current policy's re-run of
the same plan) and prints one row per headline figure. A pair whose new report is not there yet
is listed as pending; a previous report pruned from the tree is read from git at
:data:`PRUNED_AT`, the last commit that held it.

Usage:
    .venv/bin/python scripts/changes_table.py            # prints the two tables (docs/reproduce.md pastes them)
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "artifacts"
PRUNED_AT = "6b2a644"  # the last commit with the superseded D1-T v1 studies (and their policy)


RERUN_FROM = "28bfd5a"  # the last commit with the first runs of the studies re-run with their tables since
MW311_AT = "694c62e"  # the last commit with the MT10 v3 chain on its Meta-World 3.1.1 JCAC set
UNSEEDED_AT = "99d95a9"  # the last commit with the D1-T and LIBERO JCAC sets fitted before head fits were seeded


def _report(path: str, at: str | None = None) -> dict:
    """A committed report: at commit ``at``, or from the tree or, once pruned, from git at :data:`PRUNED_AT`."""
    if at is None and (ARTIFACTS / path).exists():
        return json.loads((ARTIFACTS / path).read_text())
    commit = at or PRUNED_AT
    shown = subprocess.run(["git", "show", f"{commit}:artifacts/{path}"], cwd=ROOT, capture_output=True, text=True)
    return json.loads(shown.stdout)


def _ci(value, ci) -> str:
    if value is None:
        return "—"
    if ci is None or ci[0] is None:
        return f"{value:.3f}"
    return f"{value:.3f} ({ci[0]:.3f}–{ci[1]:.3f})"


def _auroc(cell) -> str:
    return _ci(cell.get("auroc"), cell.get("ci95")) if cell and cell.get("defined") else "not defined (one class)"


def stress_rows(old: dict, new: dict, label: str) -> list[tuple[str, str, str]]:
    rows = []
    for condition, after in new["conditions"].items():
        before = old["conditions"].get(condition)
        if before is None:
            continue
        rows.append(
            (
                f"{label}: success, `{condition}`",
                _ci(before["success"], before["success_wilson95"]),
                _ci(after["success"], after["success_wilson95"]),
            )
        )
        rows.append(
            (
                f"{label}: failure AUROC of the max radius, `{condition}`",
                _auroc(before.get("auroc_max_radius")),
                _auroc(after.get("auroc_max_radius")),
            )
        )
    return rows


def jcac_rows(old: dict, new: dict, label: str) -> list[tuple[str, str, str]]:
    def coverage(report: dict, method: str) -> str:
        row = report["methods"][method]
        return _ci(row["coverage"], row["coverage_wilson95"])

    a, b = old["methods"]["JCAC"], new["methods"]["JCAC"]
    rows = [
        (f"{label}: JCAC coverage at α = {new['alpha']}", coverage(old, "JCAC"), coverage(new, "JCAC")),
        (f"{label}: JCAC mean radius (env units)", f"{a['mean_radius']:.3f}", f"{b['mean_radius']:.3f}"),
    ]
    if "MLP head" in old["methods"] and "MLP head" in new["methods"]:
        rows.append((f"{label}: MLP head coverage", coverage(old, "MLP head"), coverage(new, "MLP head")))
    return rows


def d1t_rows(old: dict, new: dict, label: str) -> list[tuple[str, str, str]]:
    def cell(row: dict) -> str:
        rate = row["successes"] / row["trials"] if row["trials"] else None
        return f"{row['successes']}/{row['trials']} = {_ci(rate, row.get('success_wilson95'))}"

    rows = [
        (f"{label}: success, {layout}", cell(old["rows"][layout]), cell(after))
        for layout, after in new["rows"].items()
        if layout in old["rows"]
    ]
    for key, what in (("auroc_context", "context score"), ("auroc_radius", "max radius")):
        if key in old and key in new:
            rows.append(
                (f"{label}: obstacle-vs-clean AUROC of the episode-mean {what}", _auroc(old[key]), _auroc(new[key]))
            )
    return rows


def _cover(c: dict) -> str:
    """A coverage count with its Wilson interval: ``covered/n = coverage (low–high)``."""
    return f"{c['covered']}/{c['n']} = {_ci(c['coverage'], c['wilson95'])}"


def closed_loop_rows(old: dict, new: dict, label: str) -> list[tuple[str, str, str]]:
    rows = []
    for condition, after in new["conditions"].items():
        before = old["conditions"].get(condition)
        if before is not None:
            rows.append(
                (f"{label}: on-policy coverage, `{condition}`", _cover(before["on_policy"]), _cover(after["on_policy"]))
            )
    for rule, result in new["replanning"].items():
        for condition, after in result["conditions"].items():
            before = old["replanning"].get(rule, {}).get("conditions", {}).get(condition)
            if before is not None:
                rows.append(
                    (
                        f"{label}: success, {rule}, `{condition}`",
                        _ci(before["success"], before["success_wilson95"]),
                        _ci(after["success"], after["success_wilson95"]),
                    )
                )
    return rows


def libero_rows(old: dict, new: dict, label: str) -> list[tuple[str, str, str]]:
    def window(r: dict) -> str:
        w = r["event_windows"][str(r["event_window"]["window"])]
        return f"{_auroc(w['auroc'])}, {w['valid_events']} events, {w['window']} steps"

    def every(r: dict) -> str:
        cells = r["event_windows"].values()
        return " / ".join(f"{w['auroc']['auroc']:.3f}" if w["auroc"].get("defined") else "—" for w in cells)

    return [
        (
            f"{label}: success",
            _ci(old["success"], old["success_wilson95"]),
            _ci(new["success"], new["success_wilson95"]),
        ),
        (
            f"{label}: episodes with a constraint event",
            f"{old['episodes_with_event']:.3f}",
            f"{new['episodes_with_event']:.3f}",
        ),
        (f"{label}: event-window AUROC, frozen window", window(old), window(new)),
        (f"{label}: event-window AUROC at 10 / 25 / 50 steps", every(old), every(new)),
    ]


def on_policy_rows(old: dict, new: dict, label: str) -> list[tuple[str, str, str]]:
    rows = []
    for condition, after in new["conditions"].items():
        before = old["conditions"].get(condition)
        for name in ("expert-state", "on-policy") if before else ():  # the study's headline pair
            if name in before["sets"] and name in after["sets"]:
                rows.append(
                    (
                        f"{label}: held-out coverage of the {name} set, `{condition}`",
                        _cover(before["sets"][name]["population"]),
                        _cover(after["sets"][name]["population"]),
                    )
                )
    return rows


def ablation_rows(old: dict, new: dict, label: str) -> list[tuple[str, str, str]]:
    def cell(row: dict) -> str:
        return f"{row['successes']}/{row['episodes']}" if row["episodes"] else "—"

    rows = []
    for variant, after in new["variants"].items():
        before = old["variants"].get(variant)
        if before is not None:
            mae = (f"{r['heldout_prefix_mae']:.4f}" for r in (before, after))
            rows += [(f"{label}: success, `{variant}`", cell(before), cell(after))]
            rows += [(f"{label}: held-out prefix MAE, `{variant}`", *mae)]
    return rows


#: (label, kind, previous policy's report, current policy's report[, the commit the previous one is read at])
PAIRS = (
    (
        "MT10 Table 2 (v1 → v3 reference)",
        jcac_rows,
        "jcac_mt10/calibration_report.json",
        "jcac_mt10_v3_mw312/calibration_report.json",
    ),
    (
        "MT10 stress (v1 → v3 reference)",
        stress_rows,
        "stress_mt10/stress_report.json",
        "stress_mt10_v3_mw312/stress_report.json",
    ),
    (
        "MT10 clean ranking (v1 → v3 reference)",
        stress_rows,
        "ranking_mt10/stress_report.json",
        "ranking_mt10_v3_mw312/stress_report.json",
    ),
    (
        "MT10 closed-loop coverage (v1 → v3 reference)",
        closed_loop_rows,
        "closed_loop_mt10/closed_loop_report.json",
        "closed_loop_mt10_v3_mw312/closed_loop_report.json",
    ),
    (
        "D1-T deployment (v1 → v2 policy)",
        d1t_rows,
        "d1t_deployment/d1t_report.json",
        "d1t_deployment_v2_rebuilt/d1t_report.json",
    ),
    (
        "LIBERO-safety, FabriVLA (the same policy, re-run)",
        libero_rows,
        "libero_safety/libero_safety_report.json",
        "libero_safety_rebuilt/libero_safety_report.json",
        RERUN_FROM,
    ),
    (
        "MT10 on-policy JCAC (the same v3 reference, first run → re-declared on the 3.1.2 JCAC set)",
        on_policy_rows,
        "on_policy_mt10/on_policy_report.json",
        "on_policy_mt10_mw312/on_policy_report.json",
        RERUN_FROM,
    ),
    (
        "Ablation, 4 MT50 tasks (the same plan, re-run)",
        ablation_rows,
        "ablation_small/ablation_report.json",
        "ablation_small/ablation_report.json",
        RERUN_FROM,
    ),
    (
        "LIBERO-safety, TinyVLA (the same policy, resumed)",
        libero_rows,
        "libero_safety_tinyvla/libero_safety_report.json",
        "libero_safety_tinyvla_rebuilt/libero_safety_report.json",
        RERUN_FROM,
    ),
)


#: the MT10 chain on the v3 reference: its JCAC set built under Meta-World 3.1.1 -> rebuilt under 3.1.2
MW312_PAIRS = tuple(
    (f"{what} (3.1.1 → 3.1.2 set)", rows, f"{name}/{report}", f"{name}_mw312/{report}", MW311_AT)
    for what, rows, name, report in (
        ("MT10 Table 2", jcac_rows, "jcac_mt10_v3", "calibration_report.json"),
        ("MT10 stress", stress_rows, "stress_mt10_v3", "stress_report.json"),
        ("MT10 clean ranking", stress_rows, "ranking_mt10_v3", "stress_report.json"),
        ("MT10 closed-loop coverage", closed_loop_rows, "closed_loop_mt10_v3", "closed_loop_report.json"),
        ("MT10 on-policy JCAC", on_policy_rows, "on_policy_mt10", "on_policy_report.json"),
    )
)


#: the D1-T and LIBERO sets rebuilt by reproduce (seeded head fits, a scores table; D1-T in place, the LIBERO sets,
#: whose frozen designs changed, in new folders), their studies re-declared
REBUILT_PAIRS = tuple(
    (f"{what} (earlier → rebuilt set)", rows, old, new, UNSEEDED_AT)
    for what, rows, old, new in (
        (  # rebuilt in place: the same path, the earlier set read from git
            "D1-T JCAC set",
            jcac_rows,
            "d1t_policy_v2/jcac/calibration_report.json",
            "d1t_policy_v2/jcac/calibration_report.json",
        ),
        ("D1-T deployment", d1t_rows, "d1t_deployment_v2/d1t_report.json", "d1t_deployment_v2_rebuilt/d1t_report.json"),
        (
            "LIBERO FabriVLA JCAC set",
            jcac_rows,
            "libero_policy/jcac/calibration_report.json",
            "libero_policy/jcac_rebuilt/calibration_report.json",
        ),
        (
            "LIBERO-safety, FabriVLA",
            libero_rows,
            "libero_safety/libero_safety_report.json",
            "libero_safety_rebuilt/libero_safety_report.json",
        ),
        (
            "LIBERO TinyVLA JCAC set",
            jcac_rows,
            "libero_tinyvla/jcac/calibration_report.json",
            "libero_tinyvla/jcac_rebuilt/calibration_report.json",
        ),
        (
            "LIBERO-safety, TinyVLA",
            libero_rows,
            "libero_safety_tinyvla/libero_safety_report.json",
            "libero_safety_tinyvla_rebuilt/libero_safety_report.json",
        ),
    )
)


#: manifest entry by output folder, for the pending lines
ENTRY_OF = {e["out"]: name for name, e in json.loads((ARTIFACTS / "manifest.json").read_text())["entries"].items()}


def table(pairs=PAIRS, columns: tuple[str, str] = ("previous policy", "current policy")) -> str:
    lines = [f"| figure | {columns[0]} | {columns[1]} |", "|---|---|---|"]
    for label, rows, old, new, *at in pairs:
        folder = Path(new).parent  # the entry's output: a study's folder, or a JCAC set's
        name = ENTRY_OF.get(f"artifacts/{folder}", folder)  # its manifest entry
        if not (ARTIFACTS / new).exists():
            lines.append(f"| {label} | `artifacts/{old}` | pending: `fabrivla-rl reproduce {name}` |")
            continue
        before, after = _report(old, *at), _report(new)
        if at and not (ARTIFACTS / folder / "tables").is_dir():  # a re-run writes its tables
            lines.append(f"| {label} | `artifacts/{old}` | pending: `fabrivla-rl reproduce {name} --force` |")
            continue
        lines += [f"| {a} | {b} | {c} |" for a, b, c in rows(before, after, label)]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(table())
    print(table(MW312_PAIRS, ("JCAC set under Meta-World 3.1.1", "under 3.1.2")))
    print(table(REBUILT_PAIRS, ("earlier JCAC set", "rebuilt set")))
