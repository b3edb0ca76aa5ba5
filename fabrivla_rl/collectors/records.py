"""Turn the rows a TorchRL collector yields into decision-table rows and one episode row."""

from __future__ import annotations

import time

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.collectors.idle import all_idle
from fabrivla_rl.data.decision_table import decision_rows
from fabrivla_rl.data.plan import PlanItem
from fabrivla_rl.data.run_buffer import EpisodeRow
from fabrivla_rl.policies.jcac.conformal import executed_scores

LATENCY_KEY = keys.LATENCY_KEY
#: The entries of a collector row that the decision table, the episode row and videos read;
#: the assembler files only these (a row has ~45 leaves; fewer leaves make filing and the
#: per-episode stack cheaper).
FILED_KEYS = (
    keys.ACTION_KEY,
    keys.PLAN_KEY,
    keys.EPISODE_SEED_KEY,
    keys.STEP_COUNT_KEY,
    keys.STATE_KEY,
    keys.TRUE_STATE_KEY,
    keys.IMAGE_KEY,
    keys.POLICY_QUERY_KEY,
    keys.JCAC_KEY,
    ("next", keys.EXECUTOR_KEY),
    ("next", keys.PLAN_ERROR_KEY),
    ("next", "done"),
    ("next", *keys.IMAGE_KEY),
    ("next", *keys.REFERENCE_KEY),
    ("next", *keys.CONSTRAINT_ONSETS_KEY),
)


class TimedPolicy(TensorDictModuleBase):
    """Times each policy call (``("policy_query", "latency_s")``) and skips batches of idle envs.

    Idle envs (see :mod:`fabrivla_rl.collectors.idle`) still get stepped by the collector;
    when a whole batch is idle the wrapped policy is not called and its outputs are zeros
    of the shapes it wrote last.
    """

    def __init__(self, policy):
        super().__init__()
        self.policy = policy
        self.in_keys = list(getattr(policy, "in_keys", []))
        self.out_keys = list(getattr(policy, "out_keys", [])) + [LATENCY_KEY]
        self._idle_outputs: TensorDictBase | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        idle = self._idle_outputs
        if idle is not None and idle.batch_size == tensordict.batch_size and all_idle(tensordict):
            return tensordict.update(idle)
        t0 = time.perf_counter()
        out = self.policy(tensordict)
        seconds = time.perf_counter() - t0
        out.set(LATENCY_KEY, torch.full(out.batch_size, seconds, dtype=torch.float64))
        if idle is None or idle.batch_size != out.batch_size:
            written = [k for k in self.out_keys if k in out.keys(include_nested=True)]
            self._idle_outputs = out.select(*written).clone().zero_()
        return out


def decision_table(rows: TensorDictBase, thumbnail_size: int, condition_index: int = 0) -> TensorDict:
    """The decision-table rows of one episode (``rows``: its collector rows, in decision order).

    ``condition_index``: the episode's condition, as an index into the plan's conditions.
    """
    nxt = rows.get("next")
    jcac = rows.get(keys.JCAC_KEY, None)
    sigma = None if jcac is None else jcac.get("sigma", None)
    reference = nxt.get(keys.REFERENCE_KEY, None)  # expert references by cloning, if collected
    score = None
    if reference is not None and sigma is not None:
        score = executed_scores(reference, rows.get(keys.ACTION_KEY).float(), sigma, nxt.get(keys.EXECUTED_STEPS_KEY))
    return decision_rows(
        prefix=rows.get(keys.ACTION_KEY),
        item=rows.get(keys.PLAN_ITEM_KEY),
        task_index=rows.get(keys.PLAN_TASK_INDEX_KEY),
        condition_index=torch.tensor(condition_index),
        seed=rows.get(keys.EPISODE_SEED_KEY),
        decision=rows.get(keys.PLAN_DECISION_KEY),
        step=rows.get(keys.STEP_COUNT_KEY),
        executed=nxt.get((keys.EXECUTOR_KEY, "executed_actions")),
        executed_steps=nxt.get(keys.EXECUTED_STEPS_KEY),
        prefix_success=nxt.get(keys.PREFIX_SUCCESS_KEY),
        observed_state=rows.get(keys.STATE_KEY),
        true_state=rows.get(keys.TRUE_STATE_KEY, None),
        state=rows.get(keys.POLICY_STATE_KEY, None),
        context=rows.get(keys.POLICY_CONTEXT_KEY, None),
        sigma=sigma,
        radius=None if jcac is None else jcac.get("radius", None),
        reference=reference,
        score=score,
        latency_s=rows.get(LATENCY_KEY, None),
        constraint_onsets=nxt.get(keys.CONSTRAINT_ONSETS_KEY, None),
        images=rows.get(keys.IMAGE_KEY, None),
        thumbnail_size=thumbnail_size,
    )


def episode_error(rows: TensorDictBase) -> str | None:
    """The error text that ended the episode, if the env caught one."""
    errors = rows.get(("next", keys.PLAN_ERROR_KEY), None)
    if errors is None:
        return None
    last = errors.tolist()[-1] if hasattr(errors, "tolist") else errors
    return last or None


def episode_row(item: PlanItem, table: TensorDict | None, error: str | None, first_k: int) -> EpisodeRow:
    """The episode-table row that summarises ``table`` (one episode's decision rows; None: none ran).

    Constraint events (suites with a monitor) come from the last decision's onsets: their
    number and, per (hazard, kind) slot, the control step it happened at (-1: never).
    """
    first_success, length, decisions, max_radius, max_first_k = None, 0, 0, None, None
    onsets = None
    if table is not None and len(table) and table["constraint_onsets"].shape[-1]:
        onsets = [int(s) for s in table["constraint_onsets"][-1]]
    if table is not None and len(table):
        steps = table["executed_steps"]
        success_at = table["prefix_success"].nonzero().flatten()
        if len(success_at):
            i = int(success_at[0])
            first_success = int(table["step"][i] + steps[i])
        length, decisions = int(steps.sum()), len(table)
        radii = table["max_radius"]
        if bool(torch.isfinite(radii).all()):
            max_radius, max_first_k = float(radii.max()), float(radii[:first_k].max())
    return EpisodeRow(
        item=item.item,
        suite=item.suite,
        task=item.task,
        split=item.split,
        episode=item.episode,
        seed=item.seed,
        condition=item.condition,
        success=first_success is not None and not error,  # an episode that failed to run never counts
        first_success_step=first_success,
        length=length,
        decisions=decisions,
        max_radius=max_radius,
        max_radius_first_k=max_first_k,
        first_k=first_k,
        constraint_events=None if onsets is None else sum(s >= 0 for s in onsets),
        constraint_onsets=onsets,
        failed=error is not None,
        error=error,
    )
