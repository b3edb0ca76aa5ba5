"""ManiSkill3's batched arrays <-> the canonical keys, in torch, with no per-env loop.

The shapes ManiSkill 3 documents for ``obs_mode="state_dict"`` and ``num_envs = N`` (every
leaf a torch tensor with a leading ``N``, on the simulation device):

==================================  ==================  ==========================================
ManiSkill                           shape               canonical
==================================  ==================  ==========================================
``obs["extra"]["tcp_pose"]``        ``(N, 7)``          state[0:3] position, state[3:6] axis-angle
                                                        (from the quaternion ``w, x, y, z``)
``obs["agent"]["qpos"]``            ``(N, 9)``          state[6:8] the two finger joints (7, 8)
``obs["agent"]``, ``obs["extra"]``  ``(N, ...)`` each   ``("privileged", "observation")``: every
                                                        leaf flattened, in ManiSkill's order
sensor data ``[cam]["rgb"]``        ``(N, H, W, 3)`` u8  ``("observation", "image", cam)`` ``(N, 3, H, W)``
``info["success"]``                 ``(N,)`` bool       ``success`` ``(N, 1)``; ``terminated``
``info["fail"]`` (some tasks)       ``(N,)`` bool       ``terminated``
``reward``                          ``(N,)`` float      ``reward`` ``(N, 1)``
==================================  ==================  ==========================================

The action is LIBERO's convention (delta position, delta axis-angle, gripper +1 closed),
each entry in [-1, 1]; ManiSkill's ``pd_ee_delta_pose`` takes the same first six entries
(0.1 m / 0.1 rad per unit) and the gripper the other way round (+1 open), so the gripper
entry is negated on the way in.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch

from fabrivla_rl.errors import EnvError

ACTION_DIM = 7
STATE_DIM = 8
GRIPPER = 6  # index of the gripper entry in the action


def quaternion_to_axis_angle(quaternion: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` unit quaternions ``(w, x, y, z)`` -> ``(..., 3)`` axis-angle vectors (angle in [0, pi])."""
    q = torch.where(quaternion[..., :1] < 0, -quaternion, quaternion)  # q and -q: the same rotation
    w, v = q[..., :1], q[..., 1:]
    norm = v.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(norm, w)
    # angle / sin(angle / 2) -> 2 as the rotation vanishes
    scale = torch.where(norm > 1e-8, angle / norm.clamp_min(1e-12), torch.full_like(norm, 2.0))
    return v * scale


def _leaf(obs: Mapping, path: Sequence[str], task: str) -> torch.Tensor:
    node = obs
    for name in path:
        if not isinstance(node, Mapping) or name not in node:
            raise EnvError(
                f"{task}: ManiSkill's observation has no {'/'.join(path)} (obs_mode must be 'state_dict' "
                "and the robot a Panda)"
            )
        node = node[name]
    return node


def canonical_state(obs: Mapping, task: str = "ManiSkill") -> torch.Tensor:
    """``(N, 8)`` float32: TCP position, TCP axis-angle, the two finger joints."""
    tcp = _leaf(obs, ("extra", "tcp_pose"), task).float()
    qpos = _leaf(obs, ("agent", "qpos"), task).float()
    if tcp.shape[-1] != 7 or qpos.shape[-1] < 9:
        raise EnvError(
            f"{task}: expected tcp_pose (N, 7) and a Panda's qpos (N, 9), got {tuple(tcp.shape)} and "
            f"{tuple(qpos.shape)}"
        )
    return torch.cat([tcp[:, :3], quaternion_to_axis_angle(tcp[:, 3:7]), qpos[:, 7:9]], dim=-1)


def privileged_observation(obs: Mapping) -> torch.Tensor:
    """``(N, P)`` float32: every leaf of ``obs["agent"]`` and ``obs["extra"]`` flattened, in their order."""
    leaves: list[torch.Tensor] = []

    def walk(node):
        for value in node.values():
            if isinstance(value, Mapping):
                walk(value)
            else:
                leaves.append(value.reshape(value.shape[0], -1).float())

    walk({"agent": obs.get("agent", {}), "extra": obs.get("extra", {})})
    return torch.cat(leaves, dim=-1)


def camera_images(sensor_data: Mapping, cameras: Sequence[str], task: str = "ManiSkill") -> dict[str, torch.Tensor]:
    """``{camera: (N, 3, H, W) uint8}`` from ManiSkill's ``{camera: {"rgb": (N, H, W, 3)}}``."""
    out = {}
    for camera in cameras:
        if camera not in sensor_data:
            raise EnvError(f"{task} has no camera '{camera}' (it has {', '.join(sensor_data) or 'none'})")
        rgb = sensor_data[camera]["rgb"]
        if rgb.ndim != 4 or rgb.shape[-1] < 3:
            raise EnvError(f"{task}: camera '{camera}' gave rgb of shape {tuple(rgb.shape)}, not (N, H, W, 3)")
        out[camera] = rgb[..., :3].permute(0, 3, 1, 2).to(torch.uint8).contiguous()
    return out


def clip_action(action: torch.Tensor) -> torch.Tensor:
    """The canonical action the simulator applies: every entry clipped to [-1, 1]."""
    if action.shape[-1] != ACTION_DIM:
        raise EnvError(f"ManiSkill's Panda takes {ACTION_DIM} action entries, got shape {tuple(action.shape)}")
    if not bool(torch.isfinite(action).all()):
        raise EnvError("the action has non-finite entries")
    return action.float().clamp(-1.0, 1.0)


def to_maniskill_action(canonical: torch.Tensor) -> torch.Tensor:
    """The ``pd_ee_delta_pose`` action of a (clipped) canonical one: the gripper entry negated."""
    out = canonical.clone()
    out[..., GRIPPER] = -out[..., GRIPPER]
    return out


def episode_flags(info: Mapping, steps: torch.Tensor, max_steps: int) -> tuple[torch.Tensor, ...]:
    """``(success, terminated, truncated)``, each ``(N,)`` bool on the CPU, from a step's ``info``.

    Terminated: ManiSkill's own rule (success or, where the task defines it, failure).
    Truncated: the suite's step limit reached without termination (ManiSkill's time limit is not used).
    """
    n = steps.shape[0]
    success = info.get("success")
    success = torch.zeros(n, dtype=torch.bool) if success is None else success.reshape(n).bool().cpu()
    fail = info.get("fail")
    terminated = success if fail is None else success | fail.reshape(n).bool().cpu()
    truncated = (steps >= max_steps) & ~terminated
    return success, terminated, truncated
