"""The D1-T scene: the authored model's physics, the env contract, layouts, scene settings and the expert."""

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from fabrivla_rl.envs import get_suite, make_decision_env
from fabrivla_rl.envs.conditions import check_condition
from fabrivla_rl.envs.suites.d1t.env import D1TEnv, Layout
from fabrivla_rl.envs.suites.d1t.expert import HOLD_OPENING, CubeToTrayExpert
from fabrivla_rl.envs.suites.d1t.model import HOME_QPOS, SUBSTEPS, load_model
from fabrivla_rl.envs.suites.d1t.tasks import CUBE_RANGE, CUBE_YAW, TRAY_RANGE
from fabrivla_rl.errors import ConfigurationError

#: Stated bounds (docs/environments.md): joint targets within TRACK_TOL rad after 1 s; penetration under
#: 10,000 control steps of uniformly random full-range joint targets at most MAX_PENETRATION m.
TRACK_TOL = 0.01
MAX_PENETRATION = 0.012


def _reset(env, seed):
    return env.reset(TensorDict({"episode_seed": seed}))


def _run_expert(env, seed, *, trace=None):
    expert = CubeToTrayExpert()
    td = _reset(env, seed)
    for _ in range(env.max_episode_steps):
        privileged = td["privileged", "observation"].numpy()
        if trace is not None:
            trace.append(privileged.copy())
        done, success = env.control_step(expert.act(privileged))
        td = env.control_output(False)
        if done:
            return success, env._ep.t
    return False, env._ep.t


def test_suite_table_and_embodiment_load_without_a_simulator():
    suite = get_suite("d1t")
    body = suite.embodiment
    assert (body.action_dim, body.state_dim, body.n_exec) == (7, 7, 10)
    assert suite.cameras == ("third_person", "wrist") and suite.tasks == ("cube_to_tray",)
    assert suite.scene_settings == {"lighting": ("day", "night"), "layout": ("clean", "obstacle")}
    model = load_model()  # package data
    assert (model.nu, model.nq) == (7, 15)
    assert model.body_subtreemass[model.body("base").id] == pytest.approx(2.08, abs=0.01)  # the documented mass


def test_the_arm_reaches_commanded_joint_targets_within_a_second():
    env = D1TEnv(cameras=())
    _reset(env, 0)
    rng = np.random.default_rng(0)
    for _ in range(4):
        target = np.append(HOME_QPOS + rng.uniform(-0.3, 0.3, 6), rng.uniform(0.0, 0.03))
        action = env.normalise(target)
        assert np.allclose(env.targets(action), target)
        for _ in range(10):  # 10 control steps = 1 s
            env.control_step(action)
        state = env._state()
        assert np.abs(state[:6] - target[:6]).max() < TRACK_TOL
        assert abs(state[6] - target[6]) < 1e-3


def test_the_gripper_holds_the_cube_while_lifting():
    env = D1TEnv(cameras=())
    trace = []
    assert _run_expert(env, 3, trace=trace)[0]
    p = np.stack(trace)
    grip, cube, opening = p[:, 7:10], p[:, 10:13], p[:, 6]
    held = (opening > HOLD_OPENING[0]) & (opening < HOLD_OPENING[1]) & (np.linalg.norm(grip - cube, axis=1) < 0.015)
    lifted = held & (cube[:, 2] > 0.05)
    assert lifted.sum() >= 5  # carried through the air for several control steps
    first, last = np.flatnonzero(held)[[0, -1]]
    assert held[first : last + 1].all()  # never dropped between grasp and release
    assert np.linalg.norm(grip[first : last + 1] - cube[first : last + 1], axis=1).max() < 0.015


def test_a_long_random_action_run_stays_finite_with_bounded_penetration():
    env = D1TEnv(cameras=())
    rng = np.random.default_rng(1)
    m, d = env.model, env.data
    worst = 0.0
    for episode in range(67):  # 67 x 150 = 10,050 control steps
        _reset(env, episode)
        for _ in range(150):
            d.ctrl[:] = env.targets(rng.uniform(-1, 1, 7))
            for _ in range(SUBSTEPS):
                mujoco.mj_step(m, d)
                if d.ncon:
                    worst = min(worst, float(d.contact.dist[: d.ncon].min()))
            assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
        assert np.abs(d.qpos[env._cube_q : env._cube_q + 2]).max() < 2.0  # the cube stays near the table
    assert -worst < MAX_PENETRATION


def test_layouts_are_seeded_inside_their_ranges_and_the_obstacle_sits_beside_the_path():
    env = D1TEnv(cameras=(), layout="obstacle")
    for seed in range(40):
        a, b = Layout.sample(seed), Layout.sample(seed, "obstacle")
        assert np.array_equal(a.cube, b.cube) and np.array_equal(a.tray, b.tray) and a.obstacle is None
        assert CUBE_RANGE[0][0] <= a.cube[0] <= CUBE_RANGE[0][1] and CUBE_RANGE[1][0] <= a.cube[1] <= CUBE_RANGE[1][1]
        assert TRAY_RANGE[0][0] <= a.tray[0] <= TRAY_RANGE[0][1] and TRAY_RANGE[1][0] <= a.tray[1] <= TRAY_RANGE[1][1]
        assert abs(a.cube_yaw) <= CUBE_YAW
    assert not np.array_equal(Layout.sample(1).cube, Layout.sample(2).cube)
    m, d = env.model, env.data
    block = m.geom("obstacle").id
    moving = [g for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == m.body("base").id] + [m.geom("cube").id]
    clearances = []
    for seed in range(10):
        gaps = []
        expert = CubeToTrayExpert()
        td = _reset(env, 100 + seed)
        obstacle = env.layout.obstacle
        assert np.allclose(d.mocap_pos[env._obstacle_mocap], obstacle)
        assert np.allclose(td["privileged", "observation"][20:23].numpy(), obstacle)  # the observation says so
        for _ in range(env.max_episode_steps):
            done, success = env.control_step(expert.act(td["privileged", "observation"].numpy()))
            td = env.control_output(False)
            # the gap between the block and the nearest arm link or the cube (mj_geomDistance)
            gaps.append(min(mujoco.mj_geomDistance(m, d, block, g, 0.3, None) for g in moving))
            if done:
                break
        assert success  # the obstacle does not block the expert
        clearances.append(min(gaps))
    assert 0.01 < min(clearances) and max(clearances) < 0.06  # near the path (measured: 2.4-3.3 cm), never in it


def test_the_expert_succeeds_on_clean_layouts_and_episodes_are_pure_functions_of_seed_and_actions():
    env = D1TEnv(cameras=())
    suite = get_suite("d1t")
    seeds = [suite.layouts.seed("test", i) for i in range(20)]
    outcomes = [_run_expert(env, s) for s in seeds]
    assert sum(s for s, _ in outcomes) >= 19
    assert max(n for _, n in outcomes) < 100  # well inside the 150-step horizon
    first = _reset(env, seeds[0])
    for _ in range(5):
        env.control_step(np.full(7, 0.3))
    after = env._state()
    _run_expert(env, seeds[1])  # anything in between
    assert torch.equal(_reset(env, seeds[0])["observation", "state"], first["observation", "state"])
    for _ in range(5):
        env.control_step(np.full(7, 0.3))
    assert np.array_equal(env._state(), after)


def test_frames_lighting_and_scene_settings_per_episode():
    env = D1TEnv(image_size=(48, 48))
    day = _reset(env, 0)
    assert day["observation", "image", "third_person"].shape == (3, 48, 48)
    env.request_scene(lighting="night", layout="obstacle")
    night = _reset(env, 0)
    assert env.scene == {"lighting": "night", "layout": "obstacle"}
    for cam in ("third_person", "wrist"):
        assert night["observation", "image", cam].float().mean() < 0.6 * day["observation", "image", cam].float().mean()
    _reset(env, 0)  # a request holds for one episode
    assert env.scene == {"lighting": "day", "layout": "clean"}
    with pytest.raises(ConfigurationError, match="choose one of day, night"):
        env.request_scene(lighting="dusk")


def test_scene_conditions_stack_through_the_decision_env_and_are_checked_per_suite():
    env = make_decision_env("d1t", "cube_to_tray", n_exec=10, cameras=(), decision_transforms=[])
    env.close()
    from fabrivla_rl.envs.conditions import condition_transforms

    control, decision = condition_transforms("lighting@night+layout@obstacle")
    env = make_decision_env(
        "d1t", "cube_to_tray", n_exec=10, cameras=(), control_transforms=control, decision_transforms=decision
    )
    td = env.reset(TensorDict({"episode_seed": 4}))
    assert env.base_env.scene == {"lighting": "night", "layout": "obstacle"}
    assert np.isfinite(td["privileged", "observation"][20:23].numpy()).all()
    td["action"] = torch.zeros(10, 7)
    assert env.step(td)["next", "executor", "executed_steps"].item() == 10  # the lean path
    assert check_condition("layout@obstacle", "d1t") == "layout@obstacle"
    with pytest.raises(ConfigurationError, match="no scene setting 'layout'"):
        check_condition("layout@obstacle", "mt50")
    with pytest.raises(ConfigurationError, match="unknown layout 'wall'"):
        check_condition("layout@wall", "d1t")
    with pytest.raises(ConfigurationError, match="needs a value"):
        check_condition("lighting")
