"""A study report's headline figures, recomputed from its compact tables with pandas alone.

What a reader of ``<study>/tables/*.parquet`` does without this package: read the episode and
decision tables, group, count, rank. Each function compares with the report's JSON and returns
one line per figure that does not recompute (empty: all do). ``fabrivla-rl reproduce --check``
runs them on every committed study (the stress study is also re-rendered whole by its own
code, :mod:`fabrivla_rl.reproduce.rerender`); the tests run them on a small study of each kind.
Only pandas and NumPy are used here, on purpose: these are the figures anyone can check.

Examples:
    >>> import pandas as pd
    >>> auroc(pd.Series([0.9, 0.1, 0.8]), pd.Series([True, False, False]))
    1.0
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd


def tables(out, pattern: str) -> pd.DataFrame:
    """The rows of every ``<out>/tables/<pattern>.parquet`` (a glob), in file order."""
    files = sorted((Path(out) / "tables").glob(f"{pattern}.parquet"))
    if not files:
        raise FileNotFoundError(f"no compact table {pattern}.parquet in {out}/tables")
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)


def auroc(scores: pd.Series, failed: pd.Series) -> float:
    """P(a failed episode scores above a successful one), ties counting half: the rank-sum form."""
    failed = failed.astype(bool).to_numpy()
    ranks = scores.rank(method="average").to_numpy()
    n_fail, n_ok = failed.sum(), (~failed).sum()
    return float((ranks[failed].sum() - n_fail * (n_fail + 1) / 2) / (n_fail * n_ok))


class _Problems(list):
    def same(self, what: str, recomputed, reported, rel: float = 1e-5) -> None:
        if isinstance(reported, float) or isinstance(recomputed, float):
            ok = np.isclose(float(recomputed), float(reported), rtol=rel, atol=1e-6)
        else:
            ok = recomputed == reported
        if not ok:
            self.append(f"{what}: {recomputed} from the tables, {reported} in the report")

    def auroc(self, what: str, row: dict | None, episodes: pd.DataFrame, column: str) -> None:
        if row and row.get("defined"):
            self.same(f"{what} AUROC", auroc(episodes[column], ~episodes["success"].astype(bool)), row["auroc"])


def _outcomes(episodes: pd.DataFrame) -> tuple[int, int]:
    return len(episodes), int(episodes["success"].sum())


def check_stress(out, report: dict) -> list[str]:
    p = _Problems()
    episodes, decisions = tables(out, "run.episodes"), tables(out, "run.decisions")
    for condition, row in report["conditions"].items():
        ep = episodes[episodes["condition"] == condition]
        p.same(f"{condition} (episodes, successes)", _outcomes(ep), (row["episodes"], row["successes"]))
        radius = decisions.loc[decisions["condition"] == condition, "max_radius"]
        p.same(f"{condition} mean decision radius", float(radius.mean()), row["decision_max_radius"]["mean"])
        p.auroc(condition, row.get("auroc_max_radius"), ep, "max_radius")
    return p


def check_closed_loop(out, report: dict) -> list[str]:
    p = _Problems()
    for rule, result in report["replanning"].items():
        episodes = tables(out, f"runs__{rule}.episodes")
        for condition, row in result["conditions"].items():
            ep = episodes[episodes["condition"] == condition]
            p.same(f"{rule} {condition} (episodes, successes)", _outcomes(ep), (row["episodes"], row["successes"]))
    decisions = tables(out, "runs__fixed-h5.decisions")  # the fixed H_e rule: the on-policy coverage
    for condition, row in report["conditions"].items():
        d = decisions[decisions["condition"] == condition]
        covered = (len(d), int((d["score"] <= report["q_hat"]).sum()))
        p.same(f"{condition} on-policy (n, covered)", covered, (row["on_policy"]["n"], row["on_policy"]["covered"]))
    return p


def check_on_policy(out, report: dict) -> list[str]:
    p = _Problems()
    calibration, ranking = tables(out, "runs__*__calibration.episodes"), tables(out, "runs__*__ranking.episodes")
    for condition, row in report["conditions"].items():
        p.same(
            f"{condition} calibration episodes",
            int((calibration["condition"] == condition).sum()),
            row["calibration_episodes"],
        )
        ep = ranking[ranking["condition"] == condition]
        failures = (len(ep), int((~ep["success"].astype(bool)).sum()))
        p.same(
            f"{condition} ranking (episodes, failures)",
            failures,
            (row["ranking"]["episodes"], row["ranking"]["failures"]),
        )
        p.auroc(condition, row["ranking"]["scores"]["raw_max_radius"]["auroc"], ep, "max_radius")
    return p


def check_libero_safety(out, report: dict) -> list[str]:
    p = _Problems()
    episodes = tables(out, "run.episodes")
    p.same("episodes", len(episodes), report["episodes"])
    p.same("success rate", float(episodes["success"].mean()), report["success"])
    p.same("failure prevalence", float((~episodes["success"].astype(bool)).mean()), report["prevalence"])
    p.auroc("first-k radius", report["auroc"], episodes, "max_radius_first_k")
    p.auroc("whole-episode radius", report["auroc_whole_episode"], episodes, "max_radius")
    return p


def check_d1t(out, report: dict) -> list[str]:
    p = _Problems()
    episodes = tables(out, "run.episodes")
    for name, row in report["rows"].items():
        ep = episodes[episodes["condition"] == row["condition"]]
        p.same(f"{name} (trials, successes)", _outcomes(ep), (row["trials"], row["successes"]))
    return p


def check_ablation(out, report: dict) -> list[str]:
    p = _Problems()
    for variant, row in report["variants"].items():
        if not row["episodes"]:  # a variant run without closed-loop episodes has no table
            continue
        episodes = tables(out, f"runs__{variant}-seed*__closed_loop.episodes")
        p.same(f"{variant} (episodes, successes)", _outcomes(episodes), (row["episodes"], row["successes"]))
    return p


def check_demo(out, report: dict) -> list[str]:
    """The demo's published report (``demo --publish``): its closed loop's outcomes and rankings, per task too."""
    p = _Problems()
    episodes = tables(out, "closed_loop/run.episodes")
    for condition, row in report["closed_loop"].items():
        ep = episodes[episodes["condition"] == condition]
        p.same(f"{condition} (episodes, successes)", _outcomes(ep), (row["episodes"], row["successes"]))
        p.auroc(condition, row.get("auroc_max_radius"), ep, "max_radius")
    for task, conditions in report["per_task"].items():
        for condition, row in conditions.items():
            ep = episodes[(episodes["task"] == task) & (episodes["condition"] == condition)]
            p.same(f"{task} {condition} (episodes, successes)", _outcomes(ep), (row["episodes"], row["successes"]))
    return p


def check_jcac(out, report: dict) -> list[str]:
    """Table 2: per method q̂ (the ⌈(n+1)(1−α)⌉-th smallest calibration score), test coverage (score <= q̂),
    mean and p90 max radius (q̂ times the scales), and coverage per task."""
    p = _Problems()
    scores = tables(out, "scores")
    for label, row in report["methods"].items():
        mine = scores[scores["method"] == label]
        calibration, test = (mine[mine["split"] == s] for s in ("calibration", "test"))
        p.same(
            f"{label} (calibration, test) decisions",
            (len(calibration), len(test)),
            (report["n"]["calibration"], report["n"]["test"]),
        )
        rank = int(np.ceil((len(calibration) + 1) * (1 - report["alpha"])))
        q_hat = float(np.sort(calibration["score"].to_numpy())[rank - 1])
        p.same(f"{label} q̂", q_hat, row["q_hat"])
        covered = test["score"] <= q_hat
        p.same(f"{label} coverage", float(covered.mean()), row["coverage"])
        p.same(f"{label} mean radius", q_hat * float(test["sigma_mean"].mean()), row["mean_radius"])
        p.same(f"{label} p90 max radius", float(np.percentile(q_hat * test["sigma_max"], 90)), row["p90_max_radius"])
        for task, cell in row["per_task"].items():
            hits = covered[test["task"] == task]
            p.same(f"{label} {task} (n, covered)", (len(hits), int(hits.sum())), (cell["n"], cell["covered"]))
    return p


#: study kind (the ``study`` command's second word; ``demo`` for the demo; ``jcac`` for Table 2)
#: -> (report file, its headline check)
CHECKS = {
    "stress": ("stress_report.json", check_stress),
    "closed-loop-coverage": ("closed_loop_report.json", check_closed_loop),
    "on-policy-jcac": ("on_policy_report.json", check_on_policy),
    "libero-safety": ("libero_safety_report.json", check_libero_safety),
    "d1t": ("d1t_report.json", check_d1t),
    "ablation": ("ablation_report.json", check_ablation),
    "demo": ("report.json", check_demo),
    "jcac": ("calibration_report.json", check_jcac),
}


def kind_of(command: list[str]) -> str | None:
    """The headline kind of a manifest entry's command: a study's kind, ``demo``, ``jcac``, or ``None``."""
    if command[:1] == ["study"]:
        return command[1] if len(command) > 1 else None
    if command[:1] in (["jcac-study"], ["calibrate"]):
        return "jcac"
    return "demo" if command[:1] == ["demo"] else None
