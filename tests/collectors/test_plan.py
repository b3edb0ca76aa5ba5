import pytest

from fabrivla_rl.collectors.claims import FileClaimBoard
from fabrivla_rl.collectors.plan import PlanItem, RunPlan, build_plan, check_plan, decision_noise_seed
from fabrivla_rl.envs.seeds import split_range
from fabrivla_rl.errors import ConfigurationError, DataError


def test_plan_is_task_major_with_split_seeds_and_round_trips(tmp_path):
    plan = build_plan(
        "mt50", ["reach-v3", "door-open-v3"], 3, splits=["eval", "test"], conditions=["nominal", "fault@3"]
    )
    assert len(plan) == 2 * 2 * 3 * 2
    assert [it.task for it in plan[:12]] == ["reach-v3"] * 12
    assert plan[0].seed == split_range("eval").seed(0) and plan[6].seed == split_range("test").seed(0)
    assert [it.item for it in plan] == list(range(len(plan)))
    plan.save(tmp_path / "plan.json")
    assert RunPlan.load(tmp_path / "plan.json") == plan


def test_noise_seeds_depend_on_episode_and_decision_not_condition():
    a, b = build_plan("mt50", ["reach-v3"], 2, conditions=["nominal", "fault@3"])[:2]
    assert a.noise_seed == b.noise_seed  # common random numbers across conditions
    other = build_plan("mt50", ["reach-v3"], 2)[1]
    assert other.noise_seed != a.noise_seed
    seeds = {decision_noise_seed(a.noise_seed, d) for d in range(100)}
    assert len(seeds) == 100


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(tasks=["reach-v9"], episodes=1), "unknown Meta-World MT50 task"),
        (dict(tasks=["reach-v3"], episodes=0), "episodes per task"),
        (dict(tasks=["reach-v3"], episodes=1, conditions=["fog"]), "unknown condition"),
        (dict(tasks=["reach-v3"], episodes=1, conditions=["fault@x"]), "integer control step"),
        (dict(tasks=["reach-v3"], episodes=1, splits=["validation"]), "unknown split"),
    ],
)
def test_bad_plans_are_refused_clearly(kwargs, message):
    with pytest.raises(ConfigurationError, match=message):
        build_plan("mt50", **kwargs)


def test_loading_a_tampered_plan_fails_clearly(tmp_path):
    path = tmp_path / "plan.json"
    build_plan("mt50", ["reach-v3"], 2).save(path)
    path.write_text(path.read_text().replace('"seed": 140001', '"seed": 7'))
    with pytest.raises(DataError, match="seed 7"):
        check_plan(RunPlan.load(path))
    path.write_text("{not json")
    with pytest.raises(DataError, match="cannot read run plan"):
        RunPlan.load(path)


def test_duplicate_items_are_refused():
    item = PlanItem(0, "mt50", "reach-v3", "eval", 0, 140000)
    with pytest.raises(ConfigurationError, match="twice"):
        RunPlan([item, PlanItem(1, "mt50", "reach-v3", "eval", 0, 140000)])


def test_file_claims_are_exclusive_and_exhaustive(tmp_path):
    board = FileClaimBoard(tmp_path / "claims")
    board.reset([5, 3, 9, 1, 0])
    a, b = FileClaimBoard(tmp_path / "claims"), FileClaimBoard(tmp_path / "claims")
    got = []
    for _ in range(4):
        got += [a.claim(), b.claim()]
    assert sorted(x for x in got if x is not None) == [0, 1, 3, 5, 9]
    assert got.count(None) == 3
    assert a.claim() is None and b.claim() is None
