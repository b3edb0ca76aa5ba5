"""Turn the rows a TorchRL collector yields into decision-table rows and one episode row."""

from __future__ import annotations

import time

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl import keys
from fabrivla_rl.collectors.plan import PlanItem
from fabrivla_rl.collectors.plan_env import DECISION_KEY, ERROR_KEY, IDLE, ITEM_KEY, TASK_INDEX_KEY
from fabrivla_rl.collectors.run_buffer import EpisodeRow

LATENCY_KEY = (keys.POLICY_QUERY_KEY, "latency_s")
_JCAC = "jcac"


class TimedPolicy(TensorDictModuleBase):
    """Times each policy call (``("policy_query", "latency_s")``) and skips batches of idle envs.

    Idle envs (plan exhausted, ``("plan", "item") == -1``) still get stepped by the
    collector; when a whole batch is idle the wrapped policy is not called and its
    outputs are zeros of the shapes it wrote last.
    """

    def __init__(self, policy):
        super().__init__()
        self.policy = policy
        self.in_keys = list(getattr(policy, "in_keys", []))
        self.out_keys = list(getattr(policy, "out_keys", [])) + [LATENCY_KEY]
        self._idle_outputs: TensorDictBase | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        items = tensordict.get(ITEM_KEY, None)
        idle = self._idle_outputs
        if (items is not None and idle is not None and idle.batch_size == tensordict.batch_size
                and bool((items == IDLE).all())):  # fmt: skip
            return tensordict.update(idle)
        t0 = time.perf_counter()
        out = self.policy(tensordict)
        seconds = time.perf_counter() - t0
        out.set(LATENCY_KEY, torch.full(out.batch_size, seconds, dtype=torch.float64))
        if idle is None or idle.batch_size != out.batch_size:
            written = [k for k in self.out_keys if k in out.keys(include_nested=True)]
            self._idle_outputs = out.select(*written).clone().zero_()
        return out


def _optional(rows: TensorDictBase, key, shape: tuple) -> torch.Tensor:
    value = rows.get(key, None)
    if value is None:
        return torch.full((len(rows), *shape), float("nan"))
    return value.float()


def thumbnails(images: TensorDictBase, size: int) -> TensorDict:
    """Area-downscaled uint8 copies of each camera's frames (``(N, 3, size, size)``)."""
    out = {}
    for cam in images.keys():
        frames = images.get(cam).float()
        out[cam] = F.interpolate(frames, size=(size, size), mode="area").round().clamp(0, 255).to(torch.uint8)
    return TensorDict(out, batch_size=images.batch_size)


def decision_table(rows: TensorDictBase, thumbnail_size: int, condition_index: int = 0) -> TensorDict:
    """The decision-table rows of one episode (``rows``: its collector rows, in decision order).

    ``condition_index``: the episode's condition, as an index into the plan's conditions.
    """
    n = len(rows)
    nxt = rows.get("next")
    prefix = rows.get(keys.ACTION_KEY).float()
    h_e, d = prefix.shape[1:]
    radius = _optional(rows, (_JCAC, "radius"), (h_e, d))
    columns = {
        "item": rows.get(ITEM_KEY).clone(),
        "task_index": rows.get(TASK_INDEX_KEY).clone(),
        "condition_index": torch.full((n,), condition_index, dtype=torch.int64),
        "seed": rows.get(keys.EPISODE_SEED_KEY).clone(),
        "decision": rows.get(DECISION_KEY).clone(),
        "step": rows.get(keys.STEP_COUNT_KEY).clone(),
        "prefix": prefix,
        "executed": nxt.get((keys.EXECUTOR_KEY, "executed_actions")).float(),
        "executed_steps": nxt.get(keys.EXECUTED_STEPS_KEY).clone(),
        "prefix_success": nxt.get(keys.PREFIX_SUCCESS_KEY).reshape(n).clone(),
        "observed_state": rows.get(keys.STATE_KEY).float(),
        "state": _optional(rows, keys.POLICY_STATE_KEY, (0,)),
        "context": _optional(rows, keys.POLICY_CONTEXT_KEY, (0,)),
        "sigma": _optional(rows, (_JCAC, "sigma"), (h_e, d)),
        "radius": radius,
        "max_radius": radius.flatten(1).amax(1),
        "mean_radius": radius.flatten(1).mean(1),
        "reference": torch.full((n, h_e, d), float("nan")),
        "score": torch.full((n,), float("nan")),
        "latency_s": _optional(rows, LATENCY_KEY, ()).double(),
    }
    images = rows.get(keys.IMAGE_KEY, None)
    if images is not None and thumbnail_size > 0:
        columns["thumbnail"] = thumbnails(images, thumbnail_size)
    return TensorDict(columns, batch_size=[n])


def episode_error(rows: TensorDictBase) -> str | None:
    """The error text that ended the episode, if the env caught one."""
    errors = rows.get(("next", ERROR_KEY), None)
    if errors is None:
        return None
    last = errors.tolist()[-1] if hasattr(errors, "tolist") else errors
    return last or None


def episode_row(item: PlanItem, table: TensorDict | None, error: str | None, first_k: int,
                constraint_events: int | None = None) -> EpisodeRow:  # fmt: skip
    """The episode-table row that summarises ``table`` (one episode's decision rows; None: none ran)."""
    first_success, length, decisions, max_radius, max_first_k = None, 0, 0, None, None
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
        task=item.task,
        split=item.split,
        episode=item.episode,
        seed=item.seed,
        condition=item.condition,
        success=first_success is not None,
        first_success_step=first_success,
        length=length,
        decisions=decisions,
        max_radius=max_radius,
        max_radius_first_k=max_first_k,
        first_k=first_k,
        constraint_events=constraint_events,
        failed=error is not None,
        error=error,
    )
