"""RavenSimEnv: the observation contract, absolute end-effector actions, seeding, states, corrupted frames."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

import torch  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from geotok.groups import matrix_to_quat_wxyz, quat_wxyz_to_matrix  # noqa: E402
from raven.sim import cameras as C  # noqa: E402
from raven.sim.env import RavenSimEnv, make  # noqa: E402

H, W = 40, 48


@pytest.fixture(scope="module")
def lift():
    env = make("Lift", height=H, width=W, seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def lift_fast():
    env = make("Lift", render=False, seed=0)
    yield env
    env.close()


def _target(pos, rot, gripper=-1.0):
    return {"target_pos": np.asarray(pos, float), "target_quat_wxyz": matrix_to_quat_wxyz(torch.as_tensor(rot, dtype=torch.float64)).numpy(), "gripper": [gripper]}


def test_observation_contract(lift):
    obs = lift.reset(seed=1)
    assert set(obs) == {"cameras", "robots"}
    assert list(obs["cameras"]) == ["agentview", "robot0_eye_in_hand"]
    for cam in obs["cameras"].values():
        assert set(cam) == {"rgb", "intrinsics", "extrinsics", "model", "distortion"}
        assert cam["rgb"].dtype == np.uint8 and cam["rgb"].shape == (H, W, 3) and cam["rgb"].flags.c_contiguous
        assert cam["intrinsics"].dtype == np.float64 and cam["intrinsics"].shape == (3, 3)
        assert cam["extrinsics"].dtype == np.float64 and cam["extrinsics"].shape == (4, 4)
        np.testing.assert_array_equal(cam["extrinsics"][3], [0, 0, 0, 1])
        assert cam["model"] == "pinhole" and cam["distortion"] is None
    rob = obs["robots"]["robot0"]
    assert set(rob) == {"eef_pos", "eef_quat_wxyz", "gripper"}
    assert rob["eef_pos"].shape == (3,) and rob["eef_quat_wxyz"].shape == (4,) and rob["gripper"].shape == (2,)
    q = rob["eef_quat_wxyz"]
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-9) and q[0] >= 0
    # the EE pose is the grip site's, the frame the OSC drives; robosuite reports it in xyzw as eef_quat_site
    site = lift.env.robots[0].eef_site_id["right"]
    np.testing.assert_allclose(rob["eef_pos"], lift.sim.data.site_xpos[site], atol=1e-12)
    np.testing.assert_allclose(quat_wxyz_to_matrix(torch.as_tensor(q)).numpy(), lift.sim.data.site_xmat[site].reshape(3, 3), atol=1e-9)
    rs = lift.env._get_observations(force_update=True)
    xyzw = rs["robot0_eef_quat_site"]
    assert abs(abs(np.dot(q, xyzw[[3, 0, 1, 2]])) - 1.0) < 1e-6
    np.testing.assert_allclose(rob["gripper"], rs["robot0_gripper_qpos"], atol=1e-12)


def test_no_render_observations_have_camera_parameters_only(lift_fast):
    obs = lift_fast.reset(seed=0)
    for cam in obs["cameras"].values():
        assert "rgb" not in cam and cam["intrinsics"].shape == (3, 3)
    with pytest.raises(RuntimeError, match="render=False"):
        lift_fast.render("agentview")



def test_a_step_can_skip_its_frames(lift):
    lift.reset(seed=0)
    hold = lift.hold_action()
    skipped, *_ = lift.step(hold, render=False)
    assert all("rgb" not in cam and cam["extrinsics"].shape == (4, 4) for cam in skipped["cameras"].values())
    rendered, *_ = lift.step(hold)
    assert all(cam["rgb"].shape == (H, W, 3) for cam in rendered["cameras"].values())


@pytest.mark.parametrize("task", ["Lift", "Stack", "PickPlaceCan", "NutAssemblySquare", "TwoArmLift"])
def test_object_lifted_tracks_the_task_object(task):
    env = make(task, render=False, seed=0)
    try:
        env.reset(seed=0)
        assert not env.object_lifted()
        body = env.spec.object_body(env.env)
        model = env.sim.model
        joint = model.joint_id2name(model.body_jntadr[model.body_name2id(body)])  # the object's free joint
        qpos = env.sim.data.get_joint_qpos(joint).copy()
        qpos[2] += 0.03
        env.sim.data.set_joint_qpos(joint, qpos)
        env.sim.forward()
        assert not env.object_lifted()  # 3 cm: below the 4 cm threshold
        qpos[2] += 0.03
        env.sim.data.set_joint_qpos(joint, qpos)
        env.sim.forward()
        assert env.object_lifted()
        env.reset(seed=1)  # the reference height is the new episode's
        assert not env.object_lifted()
    finally:
        env.close()


@pytest.mark.parametrize("task", ["Stack", "NutAssemblySquare"])
def test_object_goal_offset_is_the_object_pose_seen_from_its_goal(task):
    env = make(task, render=False, seed=0)
    try:
        env.reset(seed=0)
        model, data = env.sim.model, env.sim.data
        goal = model.body_name2id(env.spec.goal_body(env.env))
        goal_pos, goal_rot = data.body_xpos[goal].copy(), data.body_xmat[goal].reshape(3, 3).copy()
        body = env.spec.object_body(env.env)
        joint = model.joint_id2name(model.body_jntadr[model.body_name2id(body)])
        # put the object 2 cm along the goal's x, 1 cm against its y, 5 cm above it, turned 0.3 rad about its z
        offset, yaw = np.array([0.02, -0.01, 0.05]), 0.3
        goal_yaw = np.arctan2(goal_rot[1, 0], goal_rot[0, 0])  # both goals stand upright
        qpos = data.get_joint_qpos(joint).copy()
        qpos[:3] = goal_pos + goal_rot @ offset
        half = (goal_yaw + yaw) / 2
        qpos[3:] = [np.cos(half), 0.0, 0.0, np.sin(half)]  # MuJoCo's quaternion: w, x, y, z
        data.set_joint_qpos(joint, qpos)
        env.sim.forward()
        measured = env.object_goal_offset()
        np.testing.assert_allclose(measured["offset_m"], offset, atol=2e-6)
        assert measured["yaw_rad"] == pytest.approx(yaw, abs=2e-6)
        qpos[3:] = [np.cos(goal_yaw / 2 - 1.5), 0.0, 0.0, np.sin(goal_yaw / 2 - 1.5)]  # -3 rad: wrapped, not -3 + 2 pi
        data.set_joint_qpos(joint, qpos)
        env.sim.forward()
        assert env.object_goal_offset()["yaw_rad"] == pytest.approx(-3.0, abs=2e-6)
    finally:
        env.close()


def test_tasks_without_a_goal_body_have_no_goal_offset(lift_fast):
    lift_fast.reset(seed=0)
    assert lift_fast.spec.goal_body is None and lift_fast.object_goal_offset() is None


def test_seeded_reset_is_reproducible(lift_fast):
    def cube():
        return np.array(lift_fast.sim.data.body_xpos[lift_fast.env.cube_body_id])

    lift_fast.reset(seed=11)
    a = cube()
    lift_fast.reset(seed=12)
    b = cube()
    lift_fast.reset(seed=11)
    np.testing.assert_allclose(cube(), a, atol=1e-12)
    assert np.linalg.norm(a - b) > 1e-4


@pytest.mark.parametrize("mode", ["delta", "absolute"])
@pytest.mark.parametrize("robot", ["Panda", "UR5e"])
def test_commanded_target_is_reached(robot, mode):
    env = make("Lift", robots=robot, render=False, control_mode=mode)
    try:
        env.reset(seed=2)
        pos, rot = env.eef_pose()
        target = pos + np.array([0.06, -0.05, -0.08])
        target_rot = Rotation.from_rotvec([0.0, 0.0, 0.4]).as_matrix() @ Rotation.from_rotvec([0.15, 0, 0]).as_matrix() @ rot
        for _ in range(40):
            env.step({"robot0": _target(target, target_rot)})
        p, R = env.eef_pose()
        assert np.linalg.norm(p - target) < 0.006, (robot, mode, p - target)
        assert Rotation.from_matrix(R.T @ target_rot).magnitude() < np.deg2rad(2.0)
    finally:
        env.close()


def test_delta_mode_rate_limit(lift_fast):
    lift_fast.reset(seed=0)
    pos, rot = lift_fast.eef_pose()
    cmd = lift_fast.command({"robot0": _target(pos + [0.3, 0.1, 0.0], rot, 1.0)})
    assert cmd.shape == (7,)
    # far target: uniformly scaled into the unit box, direction kept, gripper passed through
    assert np.max(np.abs(cmd[:3])) == pytest.approx(1.0)
    np.testing.assert_allclose(cmd[:3] / np.linalg.norm(cmd[:3]), np.array([3, 1, 0]) / np.sqrt(10), atol=1e-9)
    assert cmd[6] == 1.0
    # near target: exactly the offset in units of the 0.05 m per-step limit (Lift: base axes = world axes)
    cmd = lift_fast.command({"robot0": _target(pos + [0.01, -0.02, 0.005], rot)})
    np.testing.assert_allclose(cmd[:3], [0.2, -0.4, 0.1], atol=1e-9)
    np.testing.assert_allclose(cmd[3:6], 0.0, atol=1e-9)


def test_two_arm_targets_with_rotated_bases():
    env = make("TwoArmLift", render=False)
    try:
        env.reset(seed=0)
        assert env.robot_names == ["robot0", "robot1"]
        # the bases face each other: their frames are rotated about z, not the world's
        for name in env.robot_names:
            _, base_rot = env.base_pose(name)
            assert abs(base_rot[0, 0]) < 0.1
        targets = {}
        for name, off in zip(env.robot_names, ([0.04, 0.03, -0.05], [-0.03, -0.04, -0.04])):
            pos, rot = env.eef_pose(name)
            targets[name] = (pos + np.array(off), Rotation.from_rotvec([0, 0, -0.3]).as_matrix() @ rot)
        for _ in range(40):
            env.step({n: _target(*targets[n]) for n in env.robot_names})
        for name in env.robot_names:
            p, R = env.eef_pose(name)
            assert np.linalg.norm(p - targets[name][0]) < 0.006, (name, p - targets[name][0])
            assert Rotation.from_matrix(R.T @ targets[name][1]).magnitude() < np.deg2rad(2.0)
    finally:
        env.close()


def test_bad_actions_raise(lift_fast):
    lift_fast.reset(seed=0)
    pos, rot = lift_fast.eef_pose()
    good = _target(pos, rot)
    with pytest.raises(ValueError, match="keys"):
        lift_fast.step({"robot1": good})
    with pytest.raises(ValueError, match="target_pos"):
        lift_fast.step({"robot0": {**good, "target_pos": [0.0, 0.0]}})
    with pytest.raises(ValueError, match="unit quaternion"):
        lift_fast.step({"robot0": {**good, "target_quat_wxyz": [1.0, 1.0, 0.0, 0.0]}})
    with pytest.raises(ValueError, match="finite"):
        lift_fast.step({"robot0": {**good, "target_pos": [np.nan, 0.0, 1.0]}})
    with pytest.raises(ValueError, match="gripper"):
        lift_fast.step({"robot0": {k: v for k, v in good.items() if k != "gripper"}})
    with pytest.raises(TypeError, match="action"):
        lift_fast.step([1, 2, 3])


def test_bad_construction_raises():
    with pytest.raises(ValueError, match="task"):
        make("NoSuchTask")
    with pytest.raises(ValueError, match="cameras"):
        make("Lift", cameras=["no_such_camera"], render=False)
    with pytest.raises(ValueError, match="robots"):
        make("TwoArmLift", robots=["Panda"], render=False)
    with pytest.raises(ValueError, match="control_mode"):
        make("Lift", control_mode="velocity", render=False)


def test_success_flag_and_horizon(lift_fast):
    lift_fast.reset(seed=0)
    assert not lift_fast.check_success()
    # lift the cube by moving it in the sim: the success flag is robosuite's _check_success
    sim = lift_fast.sim
    joint = lift_fast.env.cube.joints[0]
    qpos = sim.data.get_joint_qpos(joint).copy()
    qpos[2] += 0.2
    sim.data.set_joint_qpos(joint, qpos)
    sim.forward()
    assert lift_fast.check_success()
    env = make("Lift", render=False, horizon=3)
    try:
        env.reset(seed=0)
        dones = [env.step(env.hold_action())[2] for _ in range(3)]
        assert dones == [False, False, True]
    finally:
        env.close()


def test_sim_state_round_trip(lift_fast):
    lift_fast.reset(seed=4)
    state = lift_fast.get_sim_state()
    obs0 = lift_fast.observe()
    pos, rot = lift_fast.eef_pose()
    for _ in range(5):
        lift_fast.step({"robot0": _target(pos + [0.05, 0, 0], rot)})
    assert np.linalg.norm(lift_fast.observe()["robots"]["robot0"]["eef_pos"] - obs0["robots"]["robot0"]["eef_pos"]) > 0.01
    obs1 = lift_fast.set_sim_state(state)
    np.testing.assert_allclose(obs1["robots"]["robot0"]["eef_pos"], obs0["robots"]["robot0"]["eef_pos"], atol=1e-9)


def test_corrupted_frame_is_rerendered(lift, monkeypatch):
    lift.reset(seed=0)
    real = lift._render_opengl
    noise = np.random.default_rng(1).integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    calls = {"n": 0}

    def flaky(camera, height, width):
        calls["n"] += 1
        return noise if calls["n"] == 1 else real(camera, height, width)

    # a re-render first makes this environment's GL context current again (another one may be current: the
    # frames are noise until it is), also through the environment's counting renderer
    gl_ctx = lift.sim._render_context_offscreen.gl_ctx
    made_current = []
    monkeypatch.setattr(gl_ctx, "make_current", lambda original=gl_ctx.make_current: (made_current.append(1), original())[1])
    before = lift.corrupted_frames
    lift._raw_render = flaky
    try:
        obs = lift.observe()
    finally:
        lift._raw_render = real
    assert lift.corrupted_frames == before + 1
    assert made_current == [1]
    first = obs["cameras"]["agentview"]["rgb"]
    assert not C.is_corrupted_frame(first)
    np.testing.assert_array_equal(first, lift.render("agentview"))

    lift._raw_render = lambda camera, height, width: noise
    try:
        with pytest.raises(RuntimeError, match="corrupted"):
            lift.observe()
    finally:
        lift._raw_render = real


def test_repr_and_types(lift):
    assert isinstance(lift, RavenSimEnv)
    assert "Lift" in repr(lift)
    assert lift.camera_models == {"agentview": "pinhole", "robot0_eye_in_hand": "pinhole"}


def test_a_seeded_reset_makes_one_render_context(lift, monkeypatch):
    """A seeded reset rebuilds the scene; its render context is made once, already single-sampled (making
    it a second time cost about 0.7 s per episode on a CPU renderer), and renders the same frames as an
    environment made fresh with that seed."""
    from robosuite.utils import binding_utils

    made = []
    original = binding_utils.MjRenderContext._set_mujoco_context_and_buffers
    monkeypatch.setattr(binding_utils.MjRenderContext, "_set_mujoco_context_and_buffers",
                        lambda self: (made.append(1), original(self))[1])
    obs = lift.reset(seed=7)
    assert len(made) == 1
    assert lift.sim._render_context_offscreen.con.offSamples == 0
    fresh = make("Lift", height=H, width=W, seed=7)
    again = fresh.reset(seed=7)
    fresh.close()
    for name in lift.camera_names:
        np.testing.assert_array_equal(obs["cameras"][name]["rgb"], again["cameras"][name]["rgb"])
