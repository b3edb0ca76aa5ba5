"""What a request to the policy server holds, checked before anything reaches the policy.

A request is openpi's flat observation dict (``"observation/image/<camera>"``, ...): the
keys and their law are in :class:`RequestSpec`; a request that breaks one gets a one-line
:class:`RequestError` (the server sends it back as the error frame openpi's client raises).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict

from fabrivla_rl import keys

IMAGE_PREFIX = "observation/image/"
STATE = "observation/state"
PROMPT = "prompt"
TASK = "task"
NOISE_SEED = "noise_seed"


BATCH = "batch_size"  # this project's extension: one frame holding B observations (the collectors' batches)
MAX_BATCH = 256


def split_batch(obs) -> list[dict] | None:
    """The rows of a batched request (``batch_size`` = B, every value with a leading B), else ``None``.

    openpi's clients send one observation per frame; a collector sends its whole batch in one,
    so the server runs it as one policy call, as a local policy would (the same numbers).
    """
    if not isinstance(obs, dict) or BATCH not in obs:
        return None
    n = obs[BATCH]
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_BATCH:
        raise RequestError(f"{BATCH} must be an integer in 1..{MAX_BATCH}, got {n!r}")
    rows = [{} for _ in range(n)]
    for key, value in obs.items():
        if key == BATCH:
            continue
        if not isinstance(value, (np.ndarray, list)) or len(value) != n:
            raise RequestError(f"in a batched request {key} must hold {n} rows")
        for row, item in zip(rows, value):
            row[key] = item.item() if isinstance(item, np.generic) else item
    return rows


class RequestError(ValueError):
    """A request the server refuses (missing key, wrong dtype or shape, oversize frame, unknown task)."""


@dataclass(frozen=True)
class RequestSpec:
    """The keys a request must (or may) hold for one policy.

    * ``observation/image/<camera>``: ``uint8`` ``(H, W, 3)`` per camera the policy reads (openpi's
      height-width-channel layout), one size for all, each side at most ``max_side``;
    * ``observation/state``: ``(state_dim,)`` floats;
    * ``prompt``: the instruction (``str``), or ``task``: a task name of the suite (its instruction,
      and the key of the comparable risk, which needs it);
    * ``noise_seed`` (optional): an integer that fixes the sampling noise, so a query is reproducible.

    Examples:
        >>> spec = RequestSpec(cameras=("corner",), state_dim=4, tasks={"reach": "reach the goal"})
        >>> obs = {"observation/image/corner": np.zeros((28, 28, 3), np.uint8),
        ...        "observation/state": np.zeros(4, np.float32), "task": "reach", "noise_seed": 7}
        >>> spec.query(obs)["instruction"]
        'reach the goal'
        >>> spec.query({**obs, "noise_seed": 1.5})
        Traceback (most recent call last):
        ...
        fabrivla_rl.serving.requests.RequestError: noise_seed must be an integer, got float
    """

    cameras: tuple[str, ...]
    state_dim: int
    tasks: dict[str, str]  # task -> instruction
    max_side: int = 1024

    def describe(self) -> dict:
        """The request layout, for the metadata a client receives on connect."""
        return {
            **{f"{IMAGE_PREFIX}{c}": f"uint8 (H, W, 3), H, W <= {self.max_side}" for c in self.cameras},
            STATE: f"float ({self.state_dim},)",
            PROMPT: "str (or give task)",
            TASK: "str, one of the suite's tasks (needed for the comparable risk)",
            NOISE_SEED: "int (optional; fixes the sampling noise)",
        }

    def query(self, obs) -> TensorDict:
        """The policy's input for one request, or a :class:`RequestError` saying what is wrong."""
        if not isinstance(obs, dict):
            raise RequestError(f"a request is a dict of observations, got {type(obs).__name__}")
        images = {camera: self._image(obs, camera) for camera in self.cameras}
        if len({tuple(i.shape) for i in images.values()}) > 1:
            raise RequestError("every camera's image must have the same size")
        task = obs.get(TASK)
        if task is not None and (not isinstance(task, str) or task not in self.tasks):
            raise RequestError(f"unknown task {task!r}; the policy's tasks: {', '.join(sorted(self.tasks))}")
        prompt = obs.get(PROMPT, self.tasks.get(task) if task else None)
        if not isinstance(prompt, str) or not prompt:
            raise RequestError(f"a request needs {PROMPT!r} (a non-empty str) or {TASK!r}")
        td = TensorDict(
            {
                keys.OBSERVATION_KEY: {"image": images, "state": self._state(obs)},
                keys.INSTRUCTION_KEY: prompt,
            }
        )
        # scripted stand-ins (random) read the task's index; -1 (no task) is an idle row to them
        td.set(keys.PLAN_TASK_INDEX_KEY, torch.tensor(list(self.tasks).index(task) if task is not None else -1))
        seed = obs.get(NOISE_SEED)
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
                raise RequestError(f"{NOISE_SEED} must be an integer, got {type(seed).__name__}")
            if not -(2**63) <= int(seed) < 2**63:
                raise RequestError(f"{NOISE_SEED} must fit in int64, got {seed}")
            td.set(keys.NOISE_SEED_KEY, torch.tensor(int(seed), dtype=torch.int64))
        return td

    def _image(self, obs: dict, camera: str) -> torch.Tensor:
        key = f"{IMAGE_PREFIX}{camera}"
        if key not in obs:
            raise RequestError(f"missing {key!r} (the policy reads cameras {', '.join(self.cameras)})")
        image = obs[key]
        if not isinstance(image, np.ndarray):
            raise RequestError(f"{key} must be a numpy array, got {type(image).__name__}")
        if image.dtype != np.uint8:
            raise RequestError(f"{key} must be uint8, got {image.dtype}")
        if image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
            raise RequestError(f"{key} must be (H, W, 3), got {tuple(image.shape)}")
        if max(image.shape[:2]) > self.max_side:
            raise RequestError(
                f"{key} is {image.shape[0]}x{image.shape[1]}; the server takes at most {self.max_side} a side"
            )
        return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))

    def _state(self, obs: dict) -> torch.Tensor:
        if STATE not in obs:
            raise RequestError(f"missing {STATE!r}")
        state = obs[STATE]
        if not isinstance(state, np.ndarray) or state.dtype.kind != "f":
            raise RequestError(
                f"{STATE} must be a float numpy array, got {getattr(state, 'dtype', type(state).__name__)}"
            )
        if state.shape != (self.state_dim,):
            raise RequestError(f"{STATE} must be ({self.state_dim},), got {tuple(state.shape)}")
        if not np.isfinite(state).all():
            raise RequestError(f"{STATE} holds a non-finite value")
        return torch.from_numpy(state.astype(np.float32))
