"""The D1-T suite through the shared path: demos -> training at d = 7 -> JCAC design and study (with the
context-shift monitor) -> declared deployment study (plan -> parallel collect -> buffers -> report)."""

import json
from pathlib import Path

import numpy as np
import pytest
from tensordict import TensorDict

from fabrivla_rl import keys
from fabrivla_rl.cli import main
from fabrivla_rl.collectors import DemoConfig, collect_demos
from fabrivla_rl.data import RunBuffer
from fabrivla_rl.errors import ConfigurationError
from fabrivla_rl.pipelines.training import TrainRequest, train_policy
from fabrivla_rl.policies.context_shift import ContextShiftMonitor
from fabrivla_rl.policies.fabrivla.train import TrainConfig
from fabrivla_rl.studies.d1t.plan import D1TDeploymentPlan
from fabrivla_rl.studies.jcac.run import design_heads, run_study
from tests import study_tables
from tests.golden.reports import check_report, reseed

QUIET = {"progress": False, "say": lambda *a, **k: None}
GRID = {"transformer": {"standardize": [False]}, "mlp": {"sigma_min": [1e-3]}}


@pytest.fixture(scope="module")
def d1t_policy(tmp_path_factory):
    root = tmp_path_factory.mktemp("d1t")
    reseed()  # the golden report's inputs, whatever ran before
    collect_demos(
        DemoConfig(("cube_to_tray",), suite="d1t", split="train", episodes=2, image_size=28, image_stride=2, workers=0),
        root / "demos",
        progress=False,
    )
    train_policy(
        TrainRequest(
            data=str(root / "demos"),
            out=str(root / "policy"),
            config="tiny",
            train=TrainConfig(steps=6, batch_size=4, checkpoint_every=6),
        ),
        **QUIET,
    )
    return root, str(root / "policy" / "checkpoint")


def test_a_policy_trains_on_d1t_with_seven_action_dims_and_zero_padded_dims(d1t_policy):
    from fabrivla_rl.policies.loading import load_collection_policy

    _, checkpoint = d1t_policy
    config = json.loads((Path(checkpoint) / "config.json").read_text())
    assert (config["suite"], config["embodiment"], config["valid_action_dims"], config["state_dim"]) == ("d1t", 1, 7, 7)
    assert config["n_exec"] == min(10, config["head"]["horizon"])  # the suite's H_e = 10 (tiny: H = 8)
    assert config["head"]["action_dim"] > 7  # padded to D
    loaded = load_collection_policy(checkpoint)
    from fabrivla_rl.envs.suites.d1t.env import D1TEnv

    env = D1TEnv(image_size=(28, 28))
    td = loaded.module(env.reset(TensorDict({"episode_seed": 0, "policy_query": {"noise_seed": 3}})))
    assert td["action"].shape == (config["n_exec"], 7)
    chunk = td[keys.ACTION_CHUNK_KEY]
    model = next(m for m in loaded.module.modules() if hasattr(m, "action_norm"))
    # the padded-dim rule: beyond d = 7 the sample follows (1 - t) ε and ends at exactly 0 (normalised)
    padded = model.action_norm.normalize(chunk)[..., 7:]
    assert padded.abs().max() < 1e-5
    assert chunk[..., :7].abs().sum() > 0


@pytest.fixture(scope="module")
def study(d1t_policy):
    root, checkpoint = d1t_policy
    jcac, decisions = root / "jcac", root / "decisions"
    reseed()  # the golden report's inputs, whatever ran before
    design_heads(
        checkpoint,
        jcac,
        decisions,
        tasks="all",
        per_task={"scale_fit": 8, "dev": 5},
        alpha=0.2,
        image_size=28,
        workers=1,
        grid=GRID,
        **QUIET,
    )
    run_study(checkpoint, jcac, decisions, per_task={"calibration": 8, "test": 3}, workers=1, **QUIET)
    plan = {
        "study": "d1t",
        "out": str(root / "study"),
        "policy": checkpoint,
        "jcac": str(jcac / "calibration_transformer.json"),
        "context_monitor": str(jcac / "context_shift"),
        "episodes": 2,
        "image_size": 28,
        "workers": 2,
        "n_boot": 200,
    }
    path = root / "plan.json"
    path.write_text(json.dumps(plan))
    assert main(["study", "declare", str(path)]) == 0
    assert main(["study", "d1t", "--plan", str(path), "--no-progress"]) == 0
    return root, json.loads((root / "study" / "d1t_report.json").read_text())


def test_the_deployment_report_agrees_with_the_buffers(study):
    root, report = study
    run = RunBuffer(root / "study" / "run")
    episodes, decisions = run.episodes_frame(), run.decisions_frame()
    assert sorted(set(episodes["condition"])) == ["lighting@night", "lighting@night+layout@obstacle", "nominal"]
    assert {label: row["trials"] for label, row in report["rows"].items()} == {
        "clean": 2,
        "obstacle": 2,
        "reference: nominal": 2,
    }
    assert sum(r["decisions"] for r in report["rows"].values()) == len(decisions)
    assert sum(r["successes"] for r in report["rows"].values()) == int(episodes["success"].sum())
    monitor = ContextShiftMonitor.load(root / "jcac" / "context_shift")
    assert report["monitor"]["tau"] == monitor.threshold
    scores = monitor.score(np.stack(decisions["context"].to_numpy()))
    assert sum(r["above"] for r in report["rows"].values()) == int((scores > monitor.threshold).sum())
    obstacle = decisions["condition"] == "lighting@night+layout@obstacle"
    by_item = dict(zip(decisions["item"], decisions["condition"]))
    means = [
        np.mean(scores[(decisions["item"] == i).to_numpy()])
        for i in sorted(by_item)
        if obstacle[decisions["item"] == i].any()
    ]
    assert report["rows"]["obstacle"]["mean_score"] == pytest.approx(np.mean(means))
    assert report["auroc_context"]["defined"] and report["auroc_context"]["stratified"]
    assert len(report["trials"]) == 6
    assert (root / "study" / "d1t_report.png").stat().st_size > 0
    assert "Paper (Table 4" in (root / "study" / "d1t_report.md").read_text()


def test_the_obstacle_trials_ran_in_the_obstacle_scene_at_night(study):
    root, _ = study
    plan = json.loads((root / "study" / "run" / "plan.json").read_text())["items"]
    assert {i["split"] for i in plan} == {"test"}
    conditions = {i["condition"] for i in plan}
    seeds = {c: sorted(i["seed"] for i in plan if i["condition"] == c) for c in conditions}
    assert len(conditions) == 3 and len({tuple(v) for v in seeds.values()}) == 1  # the same layouts under each


def test_plans_are_checked():
    with pytest.raises(ConfigurationError, match="must differ"):
        D1TDeploymentPlan("o", "p", "j", obstacle="lighting@night")
    with pytest.raises(ConfigurationError, match="unknown layout"):
        D1TDeploymentPlan("o", "p", "j", obstacle="layout@wall")


def test_the_report_is_the_golden_one(study):
    root = study[0]
    out = root / "study"
    check_report("d1t", out / "d1t_report.json", root, [root], out / "lock.json")


def test_the_headline_figures_recompute_from_the_compact_tables_with_pandas_alone(study):
    study_tables.assert_headlines_recompute(study[0] / "study", "d1t")


def test_two_of_its_episodes_recollect_as_its_tables_hold_them(study):
    study_tables.assert_two_episodes_recollect(study[0] / "study")
