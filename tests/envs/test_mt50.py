import math

import metaworld.env_dict
import pytest

from fabrivla_rl.analysis.success import average_of_groups, group_scores
from fabrivla_rl.envs import get_suite
from fabrivla_rl.envs.suites.mt50 import INSTRUCTIONS, TASKS, TIERS
from fabrivla_rl.errors import ConfigurationError

SUITE = get_suite("mt50")


def tier_scores(rates):
    return group_scores(rates, TIERS)


def mt50_average(rates):
    return average_of_groups(rates, TIERS)


def test_tiers_partition_metaworld_mt50():
    tiers = [set(t) for t in TIERS.values()]
    assert [len(t) for t in TIERS.values()] == [28, 11, 6, 5]
    assert set().union(*tiers) == set(metaworld.env_dict.MT50_V3)
    assert sum(len(t) for t in tiers) == len(set().union(*tiers)) == 50  # disjoint
    assert set(INSTRUCTIONS) == set(TASKS)
    assert len(set(INSTRUCTIONS.values())) == 50  # one distinct instruction per task


def test_average_is_mean_of_tier_scores_not_of_tasks():
    rates = {t: 1.0 for t in TIERS["easy"]} | {t: 0.0 for t in TASKS if t not in TIERS["easy"]}
    assert tier_scores(rates) == {"easy": 1.0, "medium": 0.0, "hard": 0.0, "very_hard": 0.0}
    assert mt50_average(rates) == pytest.approx(0.25)
    assert sum(rates.values()) / 50 == pytest.approx(0.56)  # what a per-task mean would say


def test_average_needs_every_tier():
    with pytest.raises(ValueError, match="very_hard"):
        mt50_average({t: 1.0 for t in TASKS if t not in TIERS["very_hard"]})
    assert math.isnan(tier_scores({"reach-v3": 1.0})["hard"])


def test_unknown_task_names_are_clear_errors():
    with pytest.raises(ConfigurationError, match="did you mean reach-v3"):
        SUITE.check_task("reach-v2")
    with pytest.raises(ValueError):
        tier_scores({"not-a-task": 1.0})


def test_resolve_tasks_expands_tiers_and_dedups():
    assert SUITE.resolve_tasks("hard,push-v3") == list(TIERS["hard"])
    assert SUITE.resolve_tasks("all") == list(TASKS)
    with pytest.raises(ConfigurationError):
        SUITE.resolve_tasks(" , ")


def test_the_mt10_task_set_is_metaworlds_and_not_a_scoring_group():
    import metaworld

    suite = get_suite("mt50")
    assert suite.resolve_tasks("mt10") == list(metaworld.MT10(seed=0).train_classes)
    assert "mt10" not in suite.groups  # task sets select tasks; tiers alone form the average
    assert suite.resolve_tasks("mt10,reach-v3,button-press-v3")[-1] == "button-press-v3"
