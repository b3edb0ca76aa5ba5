"""The idle protocol: what a plan env does once the plan is exhausted.

TorchRL collectors step every env at every batch; they cannot stop one env while the
others finish. So a plan env whose claim comes back empty *idles*: its reset returns a
placeholder (a copy of its last real output, or of a template observation, so that it
stacks with real rows) whose ``("plan", "item")`` is :data:`IDLE`, and every step of a
placeholder ends it at once. Consumers skip idle rows:

* the collector's policy wrapper does not call the policy on an all-idle batch
  (:func:`all_idle`), it returns zeros of the shapes it wrote last;
* the episode assembler drops rows whose item is :data:`IDLE`;
* the driver stops the collector when every pending episode is on disk, and treats a long
  run of idle batches with episodes still missing as a stall (:data:`STALL_BATCHES`).

Examples:
    >>> td = placeholder(last_output, done=True)          # in the plan env
    >>> td.get(keys.PLAN_ITEM_KEY)                        # after annotation
    tensor(-1)
    >>> all_idle(batch), real_count(batch)                 # in the driver
    (False, 3)
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from fabrivla_rl import keys

#: ``("plan", "item")`` of an idle env's rows.
IDLE = -1
#: Batches in a row with no real row and no commit before the driver calls the run stalled.
STALL_BATCHES = 200


def placeholder(last: TensorDictBase, done: bool) -> TensorDictBase:
    """A placeholder output: ``last`` with nothing executed, no reward, and ``done`` as given."""
    td = last.clone()
    for key in ("done", "terminated", "truncated"):
        td.set(key, torch.tensor([done]))
    td.set("reward", torch.zeros(1))
    if keys.EXECUTOR_KEY in td.keys():  # nothing of a placeholder step was executed
        td.set(keys.EXECUTOR_KEY, td.get(keys.EXECUTOR_KEY).zero_())
    return td


def idle_mask(batch: TensorDictBase) -> torch.Tensor:
    return batch.get(keys.PLAN_ITEM_KEY) == IDLE


def all_idle(batch: TensorDictBase) -> bool:
    """Whether every row of ``batch`` comes from an idle env (False if the batch has no plan ids)."""
    items = batch.get(keys.PLAN_ITEM_KEY, None)
    return items is not None and bool((items == IDLE).all())


def real_count(batch: TensorDictBase) -> int:
    """How many rows of ``batch`` belong to real episodes."""
    return int((~idle_mask(batch)).sum())
