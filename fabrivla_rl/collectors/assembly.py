"""Episode assembly: file the rows a collector yields under their plan items, commit whole episodes."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict

from fabrivla_rl import keys
from fabrivla_rl.collectors.idle import IDLE
from fabrivla_rl.collectors.records import FILED_KEYS, decision_table, episode_error, episode_row
from fabrivla_rl.collectors.video import write_episode_video
from fabrivla_rl.data.plan import RunPlan
from fabrivla_rl.data.run_buffer import RunBuffer


class EpisodeAssembler:
    """Collects rows per plan item and commits each episode when its last row arrives."""

    def __init__(self, plan: RunPlan, buffer: RunBuffer, config, out: Path):
        """``config``: the run's :class:`~fabrivla_rl.collectors.CollectConfig` (thumbnails, k, video)."""
        self.plan, self.buffer, self.config, self.out = plan, buffer, config, out
        self.parts: dict[int, list] = {}
        self.condition_index = {c: i for i, c in enumerate(plan.conditions)}
        self.done = self.successes = self.decisions = 0

    def add(self, batch) -> int:
        """File each row of ``batch`` under its plan item; commit the episodes that ended."""
        rows = batch.reshape(-1).select(*FILED_KEYS, strict=False)
        items = rows.get(keys.PLAN_ITEM_KEY).tolist()
        done = rows.get(("next", "done")).reshape(len(items)).tolist()
        committed = 0
        for row, item, ended in zip(rows.unbind(0), items, done):  # one cheap view per row
            if item == IDLE:
                continue
            self.parts.setdefault(item, []).append(row)
            if ended:
                self._commit(item)
                committed += 1
        return committed

    def commit_lost(self, item: int, error: str) -> None:
        """Store an episode whose worker process died: no decisions, failed, with the error."""
        empty = TensorDict({}, batch_size=[0])
        self.buffer.commit(episode_row(self.plan[item], None, error, self.config.first_k), empty)
        self.done += 1

    def _commit(self, item: int) -> None:
        rows = torch.stack(self.parts.pop(item)).contiguous()
        rows = rows[rows.get(keys.PLAN_DECISION_KEY).argsort()]
        condition = self.condition_index[self.plan[item].condition]
        table = decision_table(rows, self.config.thumbnail_size, condition)
        row = episode_row(self.plan[item], table, episode_error(rows), self.config.first_k)
        if self.config.video and self.config.layout == "vectorized":  # one frame per decision (see video.py)
            write_episode_video(rows, self.out / "videos" / f"{item:06d}.mp4", self.config.video_rate(None))
        self.buffer.commit(row, table)
        self.done += 1
        self.successes += row.success
        self.decisions += row.decisions
