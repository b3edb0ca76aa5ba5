"""Expert-state decisions: the data JCAC is fit, calibrated and tested on.

For each held-out demonstration episode, one state is drawn uniformly among the steps
that have a stored frame and at least H_e executed actions after them, with a generator
seeded by the episode id (task, seed). The frozen policy is queried there (its recorded
frame and state); the reference prefix A* is the next H_e actions the expert executed.
Everything is in the env's action units.

The rows are decision-table rows (:mod:`fabrivla_rl.data.decision_table`, the same
writer as closed-loop runs), with ``reference`` filled and ``item = -1``. On disk::

    <dir>/decisions.json   {"schema_version", "split", "n_exec", "policy", "policy_fingerprint",
                            "dataset", "suite", "tasks", "count"}
    <dir>/table/           TensorDict memmap, batch [N]

:func:`cached_decisions` reuses a directory only if it was made from the same policy
(fingerprint, which includes H_e) and the same dataset; otherwise it rebuilds it.
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from fabrivla_rl import keys
from fabrivla_rl.data.decision_table import decision_rows
from fabrivla_rl.data.demo_dataset import DemoDataset
from fabrivla_rl.errors import DataError
from fabrivla_rl.policies.jcac.fit import Decisions

SCHEMA_VERSION = 2


def decision_step(task: str, seed: int, candidates: torch.Tensor) -> int:
    """One of ``candidates``, uniformly, from a generator seeded by the episode id."""
    g = torch.Generator().manual_seed(zlib.crc32(f"{task}/{seed}".encode()))
    return int(candidates[torch.randint(len(candidates), (1,), generator=g)])


def expert_state_decisions(policy, dataset: DemoDataset, n_exec: int, progress: bool = True) -> TensorDict:
    """Query ``policy`` (a TensorDict policy writing ``action`` and ``policy_query``) once per episode.

    The query carries what the env would have given at that step: frames, state,
    instruction, the privileged observation (for scripted stand-ins; learned policies do
    not read it), the task index and a noise seed per episode.
    """
    from fabrivla_rl.envs.suite import get_suite

    suite, tasks = get_suite(dataset.suite), dataset.tasks
    rows = []
    records = [r for r in dataset.records() if r.kept]
    for record, steps, frames in tqdm(
        dataset.episodes(), total=len(records), desc="expert-state decisions", unit="ep", disable=not progress
    ):
        length = len(steps)
        candidates = steps["has_frame"][: max(0, length - n_exec + 1)].nonzero().flatten()
        if len(candidates) == 0:
            continue
        t = decision_step(record.task, record.seed, candidates)
        image = {cam: frames["image", cam][int(steps["frame_index"][t])] for cam in frames["image"].keys()}
        task_index = torch.tensor(tasks.index(record.task))
        query = TensorDict(
            {
                keys.OBSERVATION_KEY: {"image": image, "state": steps["observation", "state"][t]},
                keys.PRIVILEGED_OBS_KEY: steps["privileged", "observation"][t],
                keys.INSTRUCTION_KEY: suite.instructions[record.task],
                keys.PLAN_TASK_INDEX_KEY: task_index,
                keys.NOISE_SEED_KEY: torch.tensor(zlib.crc32(f"{record.task}/{record.seed}/query".encode())),
            }
        )
        out = policy(query)
        rows.append(
            decision_rows(
                prefix=out.get(keys.ACTION_KEY)[None],
                task_index=task_index,
                seed=torch.tensor(record.seed),
                step=torch.tensor(t),
                observed_state=steps["observation", "state"][t][None],
                reference=steps["action"][t : t + n_exec][None],
                context=out.get(keys.POLICY_CONTEXT_KEY)[None],
                state=out.get(keys.POLICY_STATE_KEY)[None],
            )
        )
    if not rows:
        raise DataError(f"{dataset.root}: no episode has a frame with {n_exec} actions after it")
    return torch.cat(rows)


def save_decisions(table: TensorDict, path: str | Path, meta: dict) -> None:
    """Write ``table`` and ``decisions.json`` (``meta``: split, n_exec, policy, fingerprints, ...)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    table.memmap(path / "table")
    record = {"schema_version": SCHEMA_VERSION, **meta, "count": len(table)}
    (path / "decisions.json").write_text(json.dumps(record, indent=2))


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


def cached_decisions(
    policy, dataset: DemoDataset, n_exec: int, path: Path, meta: dict, progress: bool = True
) -> tuple[TensorDict, bool]:
    """The decisions of ``policy`` on ``dataset``, from ``path`` if they were made by the same
    policy (``meta["policy_fingerprint"]``, which includes H_e) on the same dataset, else
    rebuilt there. Returns ``(table, reused)``."""
    meta = {
        **meta,
        "n_exec": n_exec,
        "dataset": str(Path(dataset.root).resolve()),
        "suite": dataset.suite,
        "tasks": dataset.tasks,
    }
    if (path / "decisions.json").exists():
        try:
            table, old = load_decisions(path)
        except DataError:
            old = None
        if old is not None and all(old.get(k) == v for k, v in meta.items()):
            return table, True
        import shutil

        shutil.rmtree(path)
    table = expert_state_decisions(policy, dataset, n_exec, progress=progress)
    save_decisions(table, path, meta)
    return table, False


def as_decisions(table: TensorDict) -> Decisions:
    return Decisions(table["prefix"], table["reference"], table["context"], table["state"])


def episode_ids(table: TensorDict, tasks: list[str]) -> list[str]:
    """``"task/seed"`` per row; ``tasks`` is the task table ``task_index`` indexes."""
    return [f"{tasks[t]}/{s}" for t, s in zip(table["task_index"].tolist(), table["seed"].tolist())]
