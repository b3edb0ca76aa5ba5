"""A study report's headline figures, recomputed from its compact tables with pandas alone.

What a reader of ``<study>/tables/*.parquet`` does without this package: read the episode and
decision tables, group, count, rank. Each check compares with the committed report's JSON.
"""

from pathlib import Path

import pandas as pd
import pytest


def tables(out, pattern: str) -> pd.DataFrame:
    files = sorted((Path(out) / "tables").glob(f"{pattern}.parquet"))
    assert files, f"no compact table {pattern}.parquet in {out}/tables"
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)


def auroc(scores: pd.Series, failed: pd.Series) -> float:
    """P(a failed episode scores above a successful one), ties counting half: the rank-sum form."""
    failed = failed.astype(bool).to_numpy()
    ranks = scores.rank(method="average").to_numpy()
    n_fail, n_ok = failed.sum(), (~failed).sum()
    return float((ranks[failed].sum() - n_fail * (n_fail + 1) / 2) / (n_fail * n_ok))


def _auroc_matches(row: dict, episodes: pd.DataFrame, column: str) -> None:
    if row and row.get("defined"):
        assert auroc(episodes[column], ~episodes["success"]) == pytest.approx(row["auroc"], abs=1e-6)


def check_stress(out, report: dict) -> None:
    episodes, decisions = tables(out, "run.episodes"), tables(out, "run.decisions")
    for condition, row in report["conditions"].items():
        ep = episodes[episodes["condition"] == condition]
        assert (len(ep), int(ep["success"].sum())) == (row["episodes"], row["successes"])
        radius = decisions.loc[decisions["condition"] == condition, "max_radius"]
        assert radius.mean() == pytest.approx(row["decision_max_radius"]["mean"], rel=1e-5)
        _auroc_matches(row.get("auroc_max_radius"), ep, "max_radius")


def check_closed_loop(out, report: dict) -> None:
    q_hat = report["q_hat"]
    for rule, result in report["replanning"].items():
        episodes = tables(out, f"runs__{rule}.episodes")
        for condition, row in result["conditions"].items():
            ep = episodes[episodes["condition"] == condition]
            assert (len(ep), int(ep["success"].sum())) == (row["episodes"], row["successes"])
    decisions = tables(out, "runs__fixed-h5.decisions")  # the fixed H_e rule: the on-policy coverage
    for condition, row in report["conditions"].items():
        d = decisions[decisions["condition"] == condition]
        assert (len(d), int((d["score"] <= q_hat).sum())) == (row["on_policy"]["n"], row["on_policy"]["covered"])


def check_on_policy(out, report: dict) -> None:
    calibration, ranking = tables(out, "runs__*__calibration.episodes"), tables(out, "runs__*__ranking.episodes")
    for condition, row in report["conditions"].items():
        assert (calibration["condition"] == condition).sum() == row["calibration_episodes"]
        ep = ranking[ranking["condition"] == condition]
        assert (len(ep), int((~ep["success"]).sum())) == (row["ranking"]["episodes"], row["ranking"]["failures"])
        _auroc_matches(row["ranking"]["scores"]["raw_max_radius"]["auroc"], ep, "max_radius")


def check_libero_safety(out, report: dict) -> None:
    episodes = tables(out, "run.episodes")
    assert len(episodes) == report["episodes"]
    assert episodes["success"].mean() == pytest.approx(report["success"])
    assert (~episodes["success"]).mean() == pytest.approx(report["prevalence"])
    _auroc_matches(report["auroc"], episodes, "max_radius_first_k")
    _auroc_matches(report["auroc_whole_episode"], episodes, "max_radius")


def check_d1t(out, report: dict) -> None:
    episodes = tables(out, "run.episodes")
    for row in report["rows"].values():
        ep = episodes[episodes["condition"] == row["condition"]]
        assert (len(ep), int(ep["success"].sum())) == (row["trials"], row["successes"])
