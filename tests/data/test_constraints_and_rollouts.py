"""Constraint onsets become per-step flags in the decision table; plans repeat configurations
with different noise seeds while plans without repeats keep their seeds and JSON."""

import torch

from fabrivla_rl.collectors.plan import build_plan
from fabrivla_rl.data.decision_table import decision_rows
from fabrivla_rl.data.plan import PlanItem, RunPlan


def test_onsets_flag_the_executed_step_where_each_event_began():
    # three decisions of H_e = 5 starting at control steps 0, 5, 10; the last ran only 2 steps
    onsets = torch.tensor([[-1, -1, -1, -1], [7, -1, -1, -1], [7, 11, -1, 13]])
    rows = decision_rows(
        prefix=torch.zeros(3, 5, 7),
        step=torch.tensor([0, 5, 10]),
        executed_steps=torch.tensor([5, 5, 2]),
        constraint_onsets=onsets,
    )
    flags = rows["constraint_flags"]
    assert flags[0].tolist() == [False] * 5
    assert flags[1].tolist() == [False, True, False, False, False]  # step 7 is the 2nd step after 5
    assert flags[2].tolist() == [True, False, False, False, False]  # 11 ran; 13 lies past the 2 executed steps
    assert rows["constraint_onsets"].tolist() == onsets.tolist()


def test_without_a_monitor_the_columns_are_empty():
    rows = decision_rows(prefix=torch.zeros(2, 5, 4))
    assert rows["constraint_onsets"].shape == (2, 0) and not rows["constraint_flags"].any()


def test_rollouts_repeat_a_configuration_with_new_noise_and_keep_old_plans_unchanged():
    plain = build_plan("mt50", ["reach-v3"], 2)
    repeated = build_plan("mt50", ["reach-v3"], 2, rollouts=3)
    assert len(repeated) == 6 and [it.seed for it in repeated][:3] == [plain[0].seed] * 3
    assert repeated[0].noise_seed == plain[0].noise_seed  # rollout 0: the seed plans had before rollouts
    assert len({it.noise_seed for it in repeated}) == 6
    assert "rollout" not in plain.to_json()["items"][0] and repeated.to_json()["items"][1]["rollout"] == 1
    again = RunPlan([PlanItem(**raw) for raw in repeated.to_json()["items"]])
    assert again == repeated
