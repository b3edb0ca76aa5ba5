"""The decision table: one row per policy query, the same columns in closed-loop runs and in
expert-state decision sets. Column names are defined here and nowhere else, and
:func:`decision_rows` is the one writer.

=================  ==========  =====================================================
item, task_index   int64       episode id (plan item, or -1) and index into the task table
condition_index    int64       index into the run's conditions (``run.json``)
seed, decision     int64       layout id; decision index within the episode
step               int64       control steps executed before this decision
prefix             (H_e, d)    the executed prefix Â the policy commanded (env units)
executed           (H_e, d)    what the simulator applied (clipped; 0 after the end)
executed_steps     int64       control steps this decision ran
prefix_success     bool        success raised during this decision
observed_state     (s,)        the proprioceptive state the policy saw (noisy under state noise)
true_state         (s,)        the simulator's proprioceptive state (= observed_state unperturbed)
state, context     (D,), (e,)  the policy's normalised padded state and pooled context
sigma, radius      (H_e, d)    JCAC's σ and q̂σ (NaN without JCAC)
max_radius,        float32     max and mean of ``radius``
mean_radius
reference, score   (H_e, d),   reference prefix A* and its score max|A*−Â|/σ (expert-
                   float32     state decisions; closed-loop runs with expert references
                               by cloning, scored on the executed steps; else NaN)
latency_s          float64     wall time of the policy (+JCAC) call for this row's batch
constraint_onsets  (K,) int64  suites with a constraint monitor: the control step each
                               (hazard, kind) event first happened, as of this
                               decision's end; -1: not yet ((N, 0) without a monitor)
constraint_flags   (H_e,) bool an event began at this executed step of the prefix
thumbnail/<cam>    uint8       (3, s, s) downscaled frame the policy saw
=================  ==========  =====================================================

Columns a writer has no source for hold NaN (floats), -1 (ids) or ``False``.

Runs with a latency budget ``d`` (``CollectConfig(latency_steps=d)``): ``prefix`` is the
chunk from index ``d`` (from 0 at decision 0), and ``executed`` is what the decision's
step applied: the previous prefix's last ``d`` actions, then this prefix's first
``H_e - d`` (so ``step`` is where the policy's frame was, and the rows of an episode
concatenate to its action sequence).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase

ITEM, TASK_INDEX, CONDITION_INDEX, SEED, DECISION, STEP = (
    "item",
    "task_index",
    "condition_index",
    "seed",
    "decision",
    "step",
)
PREFIX, EXECUTED, EXECUTED_STEPS, PREFIX_SUCCESS = "prefix", "executed", "executed_steps", "prefix_success"
OBSERVED_STATE, TRUE_STATE, STATE, CONTEXT = "observed_state", "true_state", "state", "context"
SIGMA, RADIUS, MAX_RADIUS, MEAN_RADIUS = "sigma", "radius", "max_radius", "mean_radius"
REFERENCE, SCORE, LATENCY, THUMBNAIL = "reference", "score", "latency_s", "thumbnail"
CONSTRAINT_ONSETS, CONSTRAINT_FLAGS = "constraint_onsets", "constraint_flags"

#: Every column, in table order (``thumbnail`` is a sub-table keyed by camera).
COLUMNS = (
    ITEM,
    TASK_INDEX,
    CONDITION_INDEX,
    SEED,
    DECISION,
    STEP,
    PREFIX,
    EXECUTED,
    EXECUTED_STEPS,
    PREFIX_SUCCESS,
    OBSERVED_STATE,
    TRUE_STATE,
    STATE,
    CONTEXT,
    SIGMA,
    RADIUS,
    MAX_RADIUS,
    MEAN_RADIUS,
    REFERENCE,
    SCORE,
    LATENCY,
    CONSTRAINT_ONSETS,
    CONSTRAINT_FLAGS,
    THUMBNAIL,
)
#: Columns that measure time and so differ between otherwise identical runs.
TIMING_COLUMNS = (LATENCY,)


def thumbnails(images: TensorDictBase, size: int) -> TensorDict:
    """Area-downscaled uint8 copies of each camera's frames (``(N, 3, size, size)``)."""
    out = {}
    for cam in images.keys():
        frames = images.get(cam).float()
        out[cam] = F.interpolate(frames, size=(size, size), mode="area").round().clamp(0, 255).to(torch.uint8)
    return TensorDict(out, batch_size=images.batch_size)


def _ids(value, n: int) -> torch.Tensor:
    if value is None:
        return torch.full((n,), -1, dtype=torch.int64)
    value = torch.as_tensor(value, dtype=torch.int64)
    return value.expand(n).clone() if value.ndim == 0 else value.reshape(n).clone()


def _floats(value, shape: tuple, dtype=torch.float32) -> torch.Tensor:
    if value is None:
        return torch.full(shape, float("nan"), dtype=dtype)
    return torch.as_tensor(value).to(dtype).reshape(shape)


def _constraint_columns(onsets, step: torch.Tensor, executed_steps: torch.Tensor, n: int, h_e: int):
    """The onsets as given (``(N, 0)`` when absent) and, per executed step, whether an event began there."""
    if onsets is None:
        return torch.zeros(n, 0, dtype=torch.int64), torch.zeros(n, h_e, dtype=torch.bool)
    onsets = torch.as_tensor(onsets).to(torch.int64).reshape(n, -1)
    # control step step + h + 1 is the prefix's h-th executed step (steps count from 1 after reset)
    at = step[:, None, None] + 1 + torch.arange(h_e)[None, :, None]
    flags = (onsets[:, None, :] == at).any(-1) & (torch.arange(h_e)[None] < executed_steps[:, None])
    return onsets, flags


def decision_rows(
    *,
    prefix: torch.Tensor,
    item=None,
    task_index=None,
    condition_index=None,
    seed=None,
    decision=None,
    step=None,
    executed=None,
    executed_steps=None,
    prefix_success=None,
    observed_state=None,
    true_state=None,
    state=None,
    context=None,
    sigma=None,
    radius=None,
    reference=None,
    score=None,
    latency_s=None,
    constraint_onsets=None,
    images: TensorDictBase | None = None,
    thumbnail_size: int = 0,
) -> TensorDict:
    """The decision-table rows of ``N`` queries (``prefix``: ``(N, H_e, d)``); see the module docstring.

    Examples:
        >>> rows = decision_rows(prefix=torch.zeros(3, 5, 4), seed=torch.arange(3))
        >>> rows["max_radius"].isnan().all(), rows["item"].tolist()
        (tensor(True), [-1, -1, -1])
    """
    prefix = prefix.float()
    n, h_e, d = prefix.shape
    radius = _floats(radius, (n, h_e, d))

    def vector(value):  # (N, k) floats; (N, 0) when absent
        return torch.zeros(n, 0) if value is None else torch.as_tensor(value).float().reshape(n, -1)

    columns = {
        ITEM: _ids(item, n),
        TASK_INDEX: _ids(task_index, n),
        CONDITION_INDEX: _ids(condition_index, n),
        SEED: _ids(seed, n),
        DECISION: _ids(decision, n),
        STEP: _ids(step, n),
        PREFIX: prefix,
        EXECUTED: _floats(executed, (n, h_e, d)),
        EXECUTED_STEPS: _ids(executed_steps, n),
        PREFIX_SUCCESS: torch.zeros(n, dtype=torch.bool)
        if prefix_success is None
        else torch.as_tensor(prefix_success).reshape(n).clone(),
        OBSERVED_STATE: vector(observed_state),
        TRUE_STATE: vector(observed_state if true_state is None else true_state),
        STATE: vector(state),
        CONTEXT: vector(context),
        SIGMA: _floats(sigma, (n, h_e, d)),
        RADIUS: radius,
        MAX_RADIUS: radius.flatten(1).amax(1),
        MEAN_RADIUS: radius.flatten(1).mean(1),
        REFERENCE: _floats(reference, (n, h_e, d)),
        SCORE: _floats(score, (n,)),
        LATENCY: _floats(latency_s, (n,), torch.float64),
    }
    columns[CONSTRAINT_ONSETS], columns[CONSTRAINT_FLAGS] = _constraint_columns(
        constraint_onsets, columns[STEP], columns[EXECUTED_STEPS], n, h_e
    )
    if images is not None and thumbnail_size > 0:
        columns[THUMBNAIL] = thumbnails(images, thumbnail_size)
    return TensorDict(columns, batch_size=[n])
