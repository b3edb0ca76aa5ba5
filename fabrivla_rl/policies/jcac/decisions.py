"""Expert-state decisions: the data JCAC is fit, calibrated and tested on.

For each held-out demonstration episode, one state is drawn uniformly among the steps
that have a stored frame and at least H_e executed actions after them, with a generator
seeded by the episode id (task, seed). The frozen policy is queried there (its recorded
frame and state); the reference prefix A* is the next H_e actions the expert executed.
Everything is in the env's action units.

On-disk format (schema :data:`SCHEMA_VERSION`), the decision table the collectors adopt::

    <dir>/decisions.json   {"schema_version", "split", "n_exec", "policy", "count"}
    <dir>/table/           TensorDict memmap, batch [N]: task_index, seed, step,
                           prefix (H_e, d), reference (H_e, d), context (e,), state (D,)
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from fabrivla_rl import keys
from fabrivla_rl.collectors.demo_dataset import DemoDataset
from fabrivla_rl.envs.mt50 import INSTRUCTIONS, TASKS
from fabrivla_rl.errors import DataError
from fabrivla_rl.policies.jcac.fit import Decisions

SCHEMA_VERSION = 1


def decision_step(task: str, seed: int, candidates: torch.Tensor) -> int:
    """One of ``candidates``, uniformly, from a generator seeded by the episode id."""
    g = torch.Generator().manual_seed(zlib.crc32(f"{task}/{seed}".encode()))
    return int(candidates[torch.randint(len(candidates), (1,), generator=g)])


def expert_state_decisions(policy, dataset: DemoDataset, n_exec: int, progress: bool = True) -> TensorDict:
    """Query ``policy`` (a TensorDict policy writing ``action`` and ``policy_query``) once per episode."""
    rows = []
    records = [r for r in dataset.records() if r.kept]
    for record, steps, frames in tqdm(dataset.episodes(), total=len(records), desc="expert-state decisions",
                                      unit="ep", disable=not progress):  # fmt: skip
        length = len(steps)
        candidates = steps["has_frame"][: max(0, length - n_exec + 1)].nonzero().flatten()
        if len(candidates) == 0:
            continue
        t = decision_step(record.task, record.seed, candidates)
        image = {cam: frames["image", cam][int(steps["frame_index"][t])] for cam in frames["image"].keys()}
        query = TensorDict(
            {
                keys.OBSERVATION_KEY: {"image": image, "state": steps["observation", "state"][t]},
                keys.INSTRUCTION_KEY: INSTRUCTIONS[record.task],
                keys.NOISE_SEED_KEY: torch.tensor([zlib.crc32(f"{record.task}/{record.seed}/query".encode())]),
            }
        )
        out = policy(query)
        rows.append(
            {
                "task_index": torch.tensor(TASKS.index(record.task)),
                "seed": torch.tensor(record.seed),
                "step": torch.tensor(t),
                "prefix": out.get(keys.ACTION_KEY).float(),
                "reference": steps["action"][t : t + n_exec].float(),
                "context": out.get(keys.POLICY_CONTEXT_KEY).float(),
                "state": out.get(keys.POLICY_STATE_KEY).float(),
            }
        )
    if not rows:
        raise DataError(f"{dataset.root}: no episode has a frame with {n_exec} actions after it")
    return torch.stack([TensorDict(r) for r in rows])


def save_decisions(table: TensorDict, path: str | Path, split: str, n_exec: int, policy: str) -> None:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    table.memmap(path / "table")
    meta = {"schema_version": SCHEMA_VERSION, "split": split, "n_exec": n_exec, "policy": policy, "count": len(table)}
    (path / "decisions.json").write_text(json.dumps(meta, indent=2))


def load_decisions(path: str | Path) -> tuple[TensorDict, dict]:
    path = Path(path)
    try:
        meta = json.loads((path / "decisions.json").read_text())
        table = TensorDict.load_memmap(path / "table")
    except Exception as err:
        raise DataError(f"cannot read decisions in {path}: {err}") from err
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise DataError(f"{path}: decision schema {meta.get('schema_version')}, expected {SCHEMA_VERSION}")
    return table, meta


def as_decisions(table: TensorDict) -> Decisions:
    return Decisions(table["prefix"], table["reference"], table["context"], table["state"])


def episode_ids(table: TensorDict) -> list[str]:
    return [f"{TASKS[t]}/{s}" for t, s in zip(table["task_index"].tolist(), table["seed"].tolist())]
