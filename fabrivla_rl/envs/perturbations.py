"""Perturbation transforms for the stress study (§5.3), each a named run condition.

Where each sits in the executor contract (:mod:`fabrivla_rl.envs.executor`):

* control-step transforms, between the base env and the executor (they act at every
  executed control step): :class:`ActionDelay`, :class:`ActionScale`,
  :class:`ObjectDisplacement`;
* decision-level transforms, after the executor (they act on what the policy sees at a
  decision, one render each): :class:`Brightness`, :class:`StateNoise`.

Random perturbations draw from a generator seeded at every reset by the episode's layout
seed and the transform's own name, so a perturbed episode is a pure function of its plan
item, in any worker. Condition names carry the parameters, arguments separated by ``:``
(the CLI splits condition lists on commas): ``brightness@0.6``, ``state-noise@0.05``,
``delay@1``, ``xyz-scale@0.8``, ``displace@120:0.05:0.02``. Conditions stack with ``+``
(:func:`fabrivla_rl.envs.conditions.condition_transforms`).
"""

from __future__ import annotations

import zlib

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import Transform

from fabrivla_rl import keys
from fabrivla_rl.envs.cloning import Stateless
from fabrivla_rl.errors import ConfigurationError, EnvError

TRUE_STATE_KEY = keys.TRUE_STATE_KEY


def episode_generator(name: str, tensordict: TensorDictBase) -> torch.Generator:
    """A generator seeded by the episode's layout seed and ``name`` (reproducible per plan item)."""
    seed = tensordict.get(keys.EPISODE_SEED_KEY, None)
    if seed is None:
        raise EnvError(f"{name}: the env's reset output has no '{keys.EPISODE_SEED_KEY}' to seed the perturbation")
    return torch.Generator().manual_seed(zlib.crc32(f"{name}/{int(seed)}".encode()))


class Brightness(Stateless, Transform):
    """Multiplies every rendered camera image by ``factor``, rounding and clipping to uint8.

    A decision-level transform: the policy (and the stored thumbnails) see the perturbed
    frames; the simulator is untouched.

    Examples:
        >>> from fabrivla_rl.envs import make_decision_env
        >>> env = make_decision_env("mt50", "reach-v3", image_size=(32, 32), decision_transforms=[Brightness(0.6)])
    """

    def __init__(self, factor: float):
        if not factor >= 0:
            raise ConfigurationError(f"brightness factor must be >= 0, got {factor}")
        super().__init__(in_keys=[], out_keys=[])
        self.factor = float(factor)

    def _scale(self, td: TensorDictBase) -> TensorDictBase:
        images = td.get(keys.IMAGE_KEY, None)
        if images is not None:
            for camera in list(images.keys()):
                frame = images.get(camera)
                images.set(camera, (frame.float() * self.factor).round().clamp(0, 255).to(torch.uint8))
        return td

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._scale(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._scale(tensordict_reset)


class StateNoise(Transform):
    """Adds N(0, std²) noise to the proprioceptive state the policy sees at each decision.

    ``observation/state`` becomes the noisy state (what the policy saw, so the stored
    ``observed_state`` is noisy); the simulator's state is kept under
    ``observation/true_state``. The simulator itself is not perturbed.
    """

    def __init__(self, std: float):
        if not std >= 0:
            raise ConfigurationError(f"state-noise std must be >= 0, got {std}")
        super().__init__(in_keys=[], out_keys=[TRUE_STATE_KEY])
        self.std = float(std)
        self._generator: torch.Generator | None = None

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[TRUE_STATE_KEY] = observation_spec[keys.STATE_KEY].clone()
        return observation_spec

    def _noisy(self, td: TensorDictBase) -> TensorDictBase:
        state = td.get(keys.STATE_KEY)
        td.set(TRUE_STATE_KEY, state.clone())
        noise = torch.randn(state.shape, generator=self._generator, dtype=torch.float64) * self.std
        td.set(keys.STATE_KEY, (state.double() + noise).to(state.dtype))
        return td

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._noisy(next_tensordict)

    def snapshot_state(self):
        return None if self._generator is None else self._generator.get_state()

    def restore_state(self, state) -> None:
        if state is not None:
            self._generator.set_state(state)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._generator = episode_generator("state-noise", tensordict_reset)
        return self._noisy(tensordict_reset)


class ActionDelay(Transform):
    """Each control step executes the action commanded ``steps`` control steps earlier.

    The first ``steps`` control steps of an episode execute a zero action (nothing has been
    commanded yet: the arm holds still and the gripper gets no effort).
    """

    def __init__(self, steps: int = 1):
        if int(steps) < 1:
            raise ConfigurationError(f"delay needs >= 1 control step, got {steps}")
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[keys.ACTION_KEY], out_keys_inv=[keys.ACTION_KEY])
        self.steps = int(steps)
        self._queue: list[torch.Tensor] = []

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION_KEY)
        self._queue.append(action.clone())
        applied = self._queue.pop(0) if len(self._queue) > self.steps else torch.zeros_like(action)
        tensordict.set(keys.ACTION_KEY, applied)
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._queue = []
        return tensordict_reset

    def snapshot_state(self):
        return list(self._queue)  # the queued tensors are never changed in place

    def restore_state(self, state) -> None:
        self._queue = list(state)


class ActionScale(Stateless, Transform):
    """Scales the translation components (the first ``dims``, xyz) of every applied action; the gripper is untouched."""

    def __init__(self, factor: float = 0.8, dims: int = 3):
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[keys.ACTION_KEY], out_keys_inv=[keys.ACTION_KEY])
        self.factor, self.dims = float(factor), int(dims)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION_KEY).clone()
        action[..., : self.dims] *= self.factor
        tensordict.set(keys.ACTION_KEY, action)
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset


class ObjectDisplacement(Transform):
    """Moves the task's object by ``(dx, dy)`` (metres, table plane) after ``at_step`` control steps.

    The base env does the moving (``displace_object(dx, dy)``; MT50: free objects through
    their joint, fixtures through their body with the cached success target moved along,
    see :func:`fabrivla_rl.envs.suites.mt50.env.displacement_mode`). An episode that ends
    before ``at_step`` is not displaced. ``displaced_at`` records when it happened.
    """

    def __init__(self, at_step: int, dx: float, dy: float):
        if int(at_step) < 1:
            raise ConfigurationError(f"displacement step must be >= 1, got {at_step}")
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[keys.ACTION_KEY], out_keys_inv=[keys.ACTION_KEY])
        self.at_step, self.offset = int(at_step), (float(dx), float(dy))
        self._t = 0
        self.displaced_at: int | None = None

    def _base(self):
        base = self.parent.base_env
        if not hasattr(base, "displace_object"):
            raise ConfigurationError(f"{type(base).__name__} cannot displace objects (it has no displace_object)")
        return base

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._t == self.at_step:
            self._base().displace_object(*self.offset)
            self.displaced_at = self._t
        self._t += 1
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._t, self.displaced_at = 0, None
        return tensordict_reset

    def snapshot_state(self):
        return self._t, self.displaced_at  # the simulator side is the base env's snapshot

    def restore_state(self, state) -> None:
        self._t, self.displaced_at = state
