"""The ManiSkill3 suite: task table, key mapping, one-line errors, and its env over ManiSkill's documented arrays.

SAPIEN needs a Vulkan device, which this CPU machine lacks, so everything that does not
need the simulator is tested here against arrays in ManiSkill's documented shapes
(tests/synthetic_maniskill.py); the test that builds the real simulator is skipped with
the one-line reason the suite gives when it cannot (and runs where a GPU is present).
"""

import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from fabrivla_rl import keys
from fabrivla_rl.collectors import build_plan
from fabrivla_rl.envs import get_suite, make_decision_env
from fabrivla_rl.envs.executor import implements_control_step
from fabrivla_rl.envs.seeds import SPLITS
from fabrivla_rl.envs.suites.maniskill import mapping, simulator
from fabrivla_rl.envs.suites.maniskill.env import ManiSkillEnv
from fabrivla_rl.errors import ConfigurationError, EnvError
from tests.synthetic_maniskill import REFERENCE, SyntheticManiSkill, SyntheticManiSkillEnv

TASK = "PickCube-v1"


def reset(env, seeds):
    seeds = torch.as_tensor(seeds)
    return env.reset(TensorDict({keys.EPISODE_SEED_KEY: seeds}, batch_size=seeds.shape))


# -- the task table (no simulator) --------------------------------------------------------
def test_the_suite_declares_tasks_groups_instructions_and_the_standard_seed_splits():
    suite = get_suite("maniskill")
    assert {"PickCube-v1", "StackCube-v1", "PegInsertionSide-v1"} <= set(suite.tasks)
    assert sorted(t for g in suite.groups.values() for t in g) == sorted(suite.tasks)
    assert len(set(suite.instructions.values())) == len(suite.tasks)  # one distinct sentence per task
    body = suite.embodiment
    assert (body.action_dim, body.state_dim) == (7, 8)  # LIBERO's Franka conventions
    from fabrivla_rl.policies.fabrivla.config import EMBODIMENT_SLOTS

    assert EMBODIMENT_SLOTS[body.name] == EMBODIMENT_SLOTS["franka-panda"]  # the FabriVLA head's Franka slot
    assert suite.layouts.kind == "sampled" and suite.layouts.seed("eval", 3) == SPLITS["eval"].start + 3
    assert suite.vector_env is not None and suite.resolve_tasks("insertion") == ["PegInsertionSide-v1"]
    plan = build_plan("maniskill", ["PickCube-v1", "push_pull"], 2, splits=["calibration", "test"])
    assert len(plan) == 3 * 2 * 2 and len({it.seed for it in plan if it.task == TASK}) == 4
    with pytest.raises(ConfigurationError, match="unknown ManiSkill3 task 'PickCube-v2'; did you mean PickCube-v1"):
        suite.check_task("PickCube-v2")


def test_building_plans_and_reading_the_table_import_neither_maniskill_nor_sapien():
    code = (
        "import sys, json; from fabrivla_rl.collectors import build_plan; "
        "build_plan('maniskill', 'all', 2); import fabrivla_rl.envs.suites.maniskill.mapping; "
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "mani_skill" not in out and "sapien" not in out and "torch" in out


# -- the key mapping, on ManiSkill's documented shapes ------------------------------------
def test_quaternions_become_the_axis_angles_scipy_computes():
    rng = np.random.default_rng(0)
    rotations = Rotation.random(64, random_state=rng)
    xyzw = rotations.as_quat()
    wxyz = torch.tensor(np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1))
    wxyz[::2] = -wxyz[::2]  # q and -q are one rotation
    got = mapping.quaternion_to_axis_angle(wxyz).numpy()
    np.testing.assert_allclose(got, rotations.as_rotvec(), atol=1e-9)
    tiny = torch.tensor([[1.0, 1e-10, 0.0, 0.0]], dtype=torch.float64)  # no rotation: no division by ~0
    assert torch.allclose(
        mapping.quaternion_to_axis_angle(tiny), torch.tensor([[2e-10, 0.0, 0.0]], dtype=torch.float64)
    )


def test_a_batch_of_maniskill_arrays_maps_onto_the_canonical_keys():
    n, h, w = 4, 6, 5
    g = torch.Generator().manual_seed(0)
    quat = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=1)
    obs = {
        "agent": {"qpos": torch.randn(n, 9, generator=g), "qvel": torch.randn(n, 9, generator=g)},
        "extra": {
            "tcp_pose": torch.cat([torch.randn(n, 3, generator=g), quat], 1),
            "goal_pos": torch.randn(n, 3, generator=g),
            "is_grasped": torch.tensor([True, False, True, False]),
        },
    }
    state = mapping.canonical_state(obs)
    assert state.shape == (n, 8) and state.dtype == torch.float32
    assert torch.equal(state[:, :3], obs["extra"]["tcp_pose"][:, :3])
    assert torch.allclose(state[:, 3:6], mapping.quaternion_to_axis_angle(quat))
    assert torch.equal(state[:, 6:], obs["agent"]["qpos"][:, 7:9])
    privileged = mapping.privileged_observation(obs)
    assert privileged.shape == (n, 9 + 9 + 7 + 3 + 1)
    assert torch.equal(privileged[:, 25:28], obs["extra"]["goal_pos"]) and privileged[:, -1].tolist() == [1, 0, 1, 0]
    rgb = torch.randint(0, 256, (n, h, w, 3), dtype=torch.uint8, generator=g)
    images = mapping.camera_images({"base_camera": {"rgb": rgb, "depth": torch.zeros(n, h, w, 1)}}, ["base_camera"])
    assert images["base_camera"].shape == (n, 3, h, w)
    assert images["base_camera"][2, 1, 4, 3] == rgb[2, 4, 3, 1]  # (N, H, W, C) -> (N, C, H, W), pixel for pixel
    with pytest.raises(EnvError, match="has no camera 'hand_camera' \\(it has base_camera\\)"):
        mapping.camera_images({"base_camera": {"rgb": rgb}}, ["hand_camera"], TASK)
    with pytest.raises(EnvError, match="has no extra/tcp_pose"):
        mapping.canonical_state({"agent": obs["agent"], "extra": {}}, TASK)


def test_actions_are_clipped_and_the_gripper_sign_follows_maniskill():
    action = torch.tensor([[0.5, -2.0, 0.0, 0.1, 0.2, 3.0, 1.0], [0.0] * 6 + [-0.4]])
    clipped = mapping.clip_action(action)
    assert clipped.max() == 1.0 and clipped.min() == -1.0 and clipped[0, 0] == 0.5
    sent = mapping.to_maniskill_action(clipped)
    assert sent[:, 6].tolist() == pytest.approx([-1.0, 0.4])  # canonical +1 closed = ManiSkill -1
    assert torch.equal(sent[:, :6], clipped[:, :6])
    with pytest.raises(EnvError, match="takes 7 action entries"):
        mapping.clip_action(torch.zeros(2, 8))
    with pytest.raises(EnvError, match="non-finite"):
        mapping.clip_action(torch.tensor([[float("nan")] * 7]))


def test_success_failure_and_the_step_limit_set_the_episode_flags():
    steps = torch.tensor([3, 3, 10, 10])
    info = {"success": torch.tensor([True, False, False, True]), "fail": torch.tensor([False, True, False, False])}
    success, terminated, truncated = mapping.episode_flags(info, steps, max_steps=10)
    assert success.tolist() == [True, False, False, True]
    assert terminated.tolist() == [True, True, False, True]
    assert truncated.tolist() == [False, False, True, False]  # a success at the limit terminates, not truncates


# -- one-line errors ---------------------------------------------------------------------
def test_a_missing_install_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "mani_skill", None)  # makes `import mani_skill` fail
    with pytest.raises(simulator.SimulatorUnavailable) as err:
        ManiSkillEnv(TASK)
    text = str(err.value)
    assert "\n" not in text and "not installed" in text and "pip install 'fabrivla_rl[maniskill]'" in text
    dependency = simulator.missing_module_message("IPython")  # what a half-carried install says
    assert "installed but its dependency IPython cannot be imported" in dependency


@pytest.mark.parametrize(
    "said, why",
    [
        ("failed to find a rendering device", "no usable Vulkan device"),
        ("vk::createInstanceUnique: ErrorIncompatibleDriver", "no usable Vulkan device"),
        ("Required Vulkan extension VK_KHR_external_semaphore_fd is not present", "lacks VK_KHR_external_semaphore_fd"),
        ('failed to find device "cuda"', "PhysX found no CUDA device"),
        ("something else\nwith a second line", "cannot build PickCube-v1: RuntimeError: something else"),
    ],
)
def test_construction_failures_are_explained_in_one_line(said, why):
    text = simulator.explain_failure(TASK, RuntimeError(said))
    assert why in text and "\n" not in text and TASK in text


def test_the_real_simulator_builds_steps_and_renders_or_says_in_one_line_why_not():
    """On a machine with a Vulkan GPU this runs ManiSkill for real; here it checks the refusal."""
    try:
        env = ManiSkillEnv(TASK, image_size=(64, 64))
    except simulator.SimulatorUnavailable as err:
        assert "\n" not in str(err) and TASK in str(err)
        pytest.skip(f"no working SAPIEN device: {err}")
    try:
        check_env_specs(env)
        td = reset(env, 140000)
        assert td["observation", "image", "base_camera"].shape == (3, 64, 64)
        td["action"] = torch.zeros(7)
        assert env.step(td)["next", "step_count"] == 1
    finally:
        env.close()


# -- the env over ManiSkill's API (the synthetic stand-in) ---------------------------------
def test_the_unbatched_env_meets_the_env_contract_and_the_executor_takes_its_lean_path():
    env = SyntheticManiSkillEnv(TASK)
    check_env_specs(env)
    assert implements_control_step(env) and env.batch_size == ()
    td = reset(env, 7)
    assert td[keys.INSTRUCTION_KEY] == get_suite("maniskill").instructions[TASK]
    assert td[keys.EPISODE_SEED_KEY] == 7 and td["observation", "state"].shape == (8,)
    decision = make_decision_env(REFERENCE, TASK, image_size=(16, 16))
    td = reset(decision, 7)
    td["action"] = torch.zeros(5, 7)
    out = decision.step(td)["next"]
    assert out[keys.EXECUTED_STEPS_KEY] == 5 and out[keys.STEP_COUNT_KEY] == 5
    assert out["observation", "image", "base_camera"].shape == (3, 16, 16)


def test_the_batched_env_keeps_every_key_batched_and_resets_only_the_masked_sub_envs():
    n = 4
    env = SyntheticManiSkillEnv(TASK, num_envs=n)
    check_env_specs(env)
    td = reset(env, [10, 11, 12, 13])
    assert td["observation", "image", "base_camera"].shape == (n, 3, 16, 16)
    assert td["observation", "state"].shape == (n, 8) and td[keys.EPISODE_SEED_KEY].tolist() == [10, 11, 12, 13]
    assert td[keys.INSTRUCTION_KEY] == [get_suite("maniskill").instructions[TASK]] * n
    td["action"] = torch.zeros(n, 7)
    td["action"][:, 0] = 1.0
    td = env.step(td)["next"]
    assert td[keys.STEP_COUNT_KEY].tolist() == [1] * n
    before = td["privileged", "observation"].clone()
    mask = torch.tensor([False, True, False, False])
    td["_reset"] = mask[:, None]  # as TorchRL's rollouts reset: the last output plus the mask
    td[keys.EPISODE_SEED_KEY] = torch.tensor([10, 20, 12, 13])
    after = env.reset(td)
    assert after[keys.STEP_COUNT_KEY].tolist() == [1, 0, 1, 1] and after[keys.EPISODE_SEED_KEY].tolist() == [
        10,
        20,
        12,
        13,
    ]
    assert torch.equal(after["privileged", "observation"][~mask], before[~mask])  # the others were not touched
    assert not torch.equal(after["privileged", "observation"][1], before[1])


def test_a_sub_env_layout_depends_on_its_seed_alone_not_on_its_slot_or_neighbours():
    single = SyntheticManiSkillEnv(TASK)
    want = {seed: reset(single, seed)["privileged", "observation"] for seed in (5, 6, 7)}
    env = SyntheticManiSkillEnv(TASK, num_envs=3)
    got = reset(env, [7, 5, 6])["privileged", "observation"]
    for row, seed in zip(got, (7, 5, 6)):
        assert torch.equal(row, want[seed])
    env.reset(
        TensorDict(
            {"_reset": torch.tensor([[False], [False], [True]]), keys.EPISODE_SEED_KEY: torch.tensor([0, 0, 5])},
            batch_size=[3],
        )
    )
    sim = env._sim
    assert sim.reset_calls[-1] == ([5, 5, 5], [2])  # the reset seed first (and its own): ManiSkill seeds torch from it
    assert torch.equal(env.control_output(render=False)["privileged", "observation"][2], want[5])


def test_bad_actions_and_sizes_are_refused_with_clear_errors():
    env = SyntheticManiSkillEnv(TASK, num_envs=2)
    reset(env, [1, 2])
    with pytest.raises(EnvError, match=r"expected actions of shape \(2, 7\)"):
        env.control_step(torch.zeros(3, 7))
    with pytest.raises(ConfigurationError, match="num_envs must be >= 1"):
        SyntheticManiSkillEnv(TASK, num_envs=0)
    with pytest.raises(ConfigurationError, match="runs 2 sub-envs, not 3"):
        ManiSkillEnv(TASK, num_envs=3, simulator=SyntheticManiSkill(2))
    with pytest.raises(ConfigurationError, match="unknown ManiSkill3 task"):
        SyntheticManiSkillEnv("OpenCabinetDrawer-v1")
    one = SyntheticManiSkillEnv(TASK, max_episode_steps=1)
    reset(one, 3)
    assert one.control_step(np.zeros(7)) == (True, False)  # truncated at the limit
    with pytest.raises(EnvError, match="step after the episode ended"):
        one.control_step(np.zeros(7))
