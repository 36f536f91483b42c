"""The deployment loop and the recorder on the robosuite backend (a simulated UR5e), plus their stop guarantees.

The simulation stands in for the hardware behind the same protocols, so these tests run the real path: frames
with camera parameters -> observation -> policy -> safety filter -> arm, and teleop -> safety -> arm -> dataset.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from scipy.spatial.transform import Rotation

from raven.real.control_loop import ControlLoop
from raven.real.protocols import ArmState, CameraFrame, TeleopCommand
from raven.real.safety import SafetyFilter, SafetyLimits
from example_scripts import load_script
from tiny_models import shrink_raven

pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[2]
SIZE = 64
# around the UR5e's start pose in robosuite's Lift scene (TCP at about (-0.23, -0.02, 0.98)); frame age and sync
# limits generous, since a loaded CI machine can starve the simulated cameras' threads for seconds (a 5.4 s old frame
# was seen): the stale-frame and out-of-sync stops are tested below with limits of their own
LIMITS = SafetyLimits(workspace_min=(-0.45, -0.3, 0.85), workspace_max=(0.1, 0.3, 1.05), max_translation_per_step=0.02,
                      max_rotation_per_step=0.1, stale_frame_timeout_s=30.0, sync_tolerance_s=10.0)


@pytest.fixture(scope="module")
def sim():
    from raven.real.sim_backend import SimRobot

    robot = SimRobot("Lift", "UR5e", height=SIZE, width=SIZE, seed=0, control_freq=5)
    robot.connect()
    yield robot
    robot.close()


@pytest.fixture
def hw(sim):
    arm = sim.arm("robot0")
    cams = {name: sim.camera(name) for name in sim.camera_names}
    for c in cams.values():
        c.stall(False)
    return arm, cams


class StandInPolicy:
    """Follows the RavenPolicy interface: a chunk of 16 absolute targets, the first 8 executed one per call.

    The targets fly 2 m up and rotate 1 rad about z: far outside the workspace and the step limits.
    """

    horizon, n_action_steps = 16, 8

    def __init__(self, fail_at: int | None = None, error: type[BaseException] = RuntimeError):
        self.fail_at, self.error = fail_at, error
        self.calls = self.chunks = self.resets = 0
        self.queue: list[dict] = []
        self.observations: list[dict] = []

    def reset(self):
        self.resets += 1
        self.queue.clear()

    def predict_action_chunk(self, obs):
        self.chunks += 1
        r = obs["robots"]["robot0"]
        rot = Rotation.from_quat(np.roll(r["eef_quat_wxyz"], -1))
        steps = np.linspace(1, 2, self.horizon)
        return {"robot0": {
            "target_pos": r["eef_pos"] + np.outer(steps, [0.0, 0.0, 1.0]),
            "target_quat_wxyz": np.stack(
                [np.roll((Rotation.from_rotvec([0, 0, s]) * rot).as_quat(), 1) for s in steps]),
            "gripper": np.ones((self.horizon, 1)),
        }}

    def select_action(self, obs):
        self.calls += 1
        self.observations.append(obs)
        if self.fail_at is not None and self.calls == self.fail_at:
            raise self.error("policy failure")
        if not self.queue:
            chunk = self.predict_action_chunk(obs)
            self.queue = [{"robot0": {k: v[i] for k, v in chunk["robot0"].items()}} for i in range(self.n_action_steps)]
        return self.queue.pop(0)


def run_loop(arm, cams, policy, steps, limits=LIMITS, **kw):
    states = []
    loop = ControlLoop(arm, cams, policy, SafetyFilter(limits), rate_hz=50.0, max_steps=steps,
                       on_step=lambda info: states.append(info), **kw)
    return loop.run(), states


def test_deploy_loop_streams_8_of_16_through_the_safety_filter(hw):
    arm, cams = hw
    arm.commands.clear()
    policy = StandInPolicy()
    result, infos = run_loop(arm, cams, policy, 12)
    assert result.reason == "max_steps" and result.steps == 12 and result.error is None
    assert policy.resets == 1 and policy.calls == 12 and policy.chunks == 2  # 8 steps per chunk
    assert len(arm.commands) == 12 and arm.stopped
    assert result.modified_commands == 12  # every target was out of reach
    lo, hi = np.array(LIMITS.workspace_min), np.array(LIMITS.workspace_max)
    for info in infos:
        obs = info.obs
        assert sorted(obs["cameras"]) == ["agentview", "robot0_eye_in_hand"]
        for cam in obs["cameras"].values():
            assert cam["rgb"].shape == (SIZE, SIZE, 3) and cam["rgb"].dtype == np.uint8
            assert cam["intrinsics"].shape == (3, 3) and cam["extrinsics"].shape == (4, 4)
        cur = np.eye(4)
        cur[:3, :3] = Rotation.from_quat(np.roll(obs["robots"]["robot0"]["eef_quat_wxyz"], -1)).as_matrix()
        cur[:3, 3] = obs["robots"]["robot0"]["eef_pos"]
        cmd = info.commands["robot0"].pose.as_matrix().numpy()
        assert np.linalg.norm(cmd[:3, 3] - cur[:3, 3]) <= LIMITS.max_translation_per_step + 1e-9
        assert np.linalg.norm(Rotation.from_matrix(cur[:3, :3].T @ cmd[:3, :3]).as_rotvec()) <= 0.1 + 1e-6
        assert np.all(cmd[:3, 3] <= hi + 1e-12) and np.all(cmd[:3, 3] >= lo - 1e-12)
        assert info.commands["robot0"].gripper == 1.0
    # the arm moved up towards the (clamped) target; the wrist camera moved with it, the fixed one did not
    first, last = infos[0].obs, infos[-1].obs
    assert last["robots"]["robot0"]["eef_pos"][2] > first["robots"]["robot0"]["eef_pos"][2] + 0.03
    wrist = [i.obs["cameras"]["robot0_eye_in_hand"]["extrinsics"] for i in (infos[0], infos[-1])]
    assert np.abs(wrist[0] - wrist[1]).max() > 0.01
    np.testing.assert_array_equal(first["cameras"]["agentview"]["extrinsics"],
                                  last["cameras"]["agentview"]["extrinsics"])


def test_dry_run_commands_nothing(hw):
    arm, cams = hw
    arm.commands.clear()
    result, infos = run_loop(arm, cams, StandInPolicy(), 3, dry_run=True)
    assert result.steps == 3 and len(infos) == 3 and arm.commands == [] and arm.stopped


def test_stale_frames_stop_the_arm(hw):
    arm, cams = hw
    arm.commands.clear()
    limits = SafetyLimits(workspace_min=LIMITS.workspace_min, workspace_max=LIMITS.workspace_max,
                          stale_frame_timeout_s=0.3, sync_tolerance_s=10.0)
    cams["agentview"].stall()
    result, _ = run_loop(arm, cams, StandInPolicy(), 1000, limits=limits)
    assert result.reason == "safety" and "stale frame from camera 'agentview'" in str(result.error)
    assert 0 < result.steps < 1000 and len(arm.commands) == result.steps and arm.stopped


def test_unsynchronised_frames_stop_the_arm(hw):
    arm, cams = hw
    limits = SafetyLimits(workspace_min=LIMITS.workspace_min, workspace_max=LIMITS.workspace_max,
                          stale_frame_timeout_s=10.0, sync_tolerance_s=0.2)
    cams["agentview"].stall()
    result, _ = run_loop(arm, cams, StandInPolicy(), 1000, limits=limits)
    assert result.reason == "safety" and "out of sync" in str(result.error) and arm.stopped


def test_ctrl_c_stops_the_arm(hw):
    arm, cams = hw
    arm.commands.clear()
    result, _ = run_loop(arm, cams, StandInPolicy(fail_at=3, error=KeyboardInterrupt), 10)
    assert result.reason == "interrupted" and result.steps == 2 and len(arm.commands) == 2 and arm.stopped


def test_an_exception_stops_the_arm_and_propagates(hw):
    arm, cams = hw
    arm.commands.clear()
    arm.stop_calls = 0
    with pytest.raises(RuntimeError, match="policy failure"):
        run_loop(arm, cams, StandInPolicy(fail_at=2), 10)
    assert len(arm.commands) == 1 and arm.stopped and arm.stop_calls == 1


def test_real_tiny_policy_drives_the_sim(hw, tiny_checkpoint):
    from raven.checkpoint import load_policy

    arm, cams = hw
    arm.commands.clear()
    policy = load_policy(tiny_checkpoint, n_action_steps=8)
    result, infos = run_loop(arm, cams, policy, 3)
    assert result.reason == "max_steps" and len(arm.commands) == 3 and arm.stopped
    for info in infos:
        a = info.action["robot0"]
        assert a["target_pos"].shape == (3,) and a["target_quat_wxyz"].shape == (4,) and a["gripper"].shape == (1,)
        assert np.all(np.isfinite(info.commands["robot0"].pose.as_matrix().numpy()))


# ----------------------------------------------------------------------------------------------------------------
# the loop's guarantees with stand-in hardware (no simulation)
# ----------------------------------------------------------------------------------------------------------------


class FakeArm:
    name = "robot0"

    def __init__(self, fail_on_command=False):
        from geotok.groups import SE3

        self.pose = SE3.from_matrix(torch.from_numpy(np.block([[np.eye(3), np.array([[0.0], [0.0], [0.5]])],
                                                               [np.zeros((1, 3)), np.ones((1, 1))]])))
        self.log: list[str] = []
        self.fail = fail_on_command

    def connect(self): self.log.append("connect")
    def close(self): self.log.append("close")
    def __enter__(self): return self
    def __exit__(self, *a): self.close()

    def read_state(self):
        import time

        return ArmState(self.pose, np.zeros(1), time.monotonic())

    def command(self, command):
        self.log.append("command")
        if self.fail:
            raise ConnectionError("lost the robot")

    def stop(self): self.log.append("stop")


class FakeCamera:
    name = "agentview"

    def connect(self): pass
    def close(self): pass
    def __enter__(self): return self
    def __exit__(self, *a): pass

    def grab(self):
        import time

        return CameraFrame(np.zeros((8, 8, 3), np.uint8), time.monotonic(), np.eye(3), np.eye(4), "pinhole")


def test_arm_failure_still_stops_and_invalid_actions_move_nothing():
    limits = SafetyLimits(workspace_min=(-1, -1, 0), workspace_max=(1, 1, 1))
    arm = FakeArm(fail_on_command=True)
    with pytest.raises(ConnectionError, match="lost the robot"):
        ControlLoop(arm, {"agentview": FakeCamera()}, StandInPolicy(), SafetyFilter(limits), max_steps=3).run()
    assert arm.log == ["command", "stop"]

    class NaNPolicy(StandInPolicy):
        def select_action(self, obs):
            a = super().select_action(obs)
            a["robot0"]["target_pos"] = np.array([np.nan, 0.0, 0.0])
            return a

    arm = FakeArm()
    result = ControlLoop(arm, {"agentview": FakeCamera()}, NaNPolicy(), SafetyFilter(limits), max_steps=3).run()
    assert result.reason == "safety" and "invalid action for 'robot0'" in str(result.error)
    assert arm.log == ["stop"]
    with pytest.raises(TypeError, match="policy must have reset"):
        ControlLoop(arm, {"agentview": FakeCamera()}, object(), SafetyFilter(limits))
    with pytest.raises(ValueError, match="the policy executes 8; build the policy with n_action_steps=4"):
        ControlLoop(arm, {"agentview": FakeCamera()}, StandInPolicy(), SafetyFilter(limits), n_action_steps=4)
    with pytest.raises(ValueError, match="rate_hz must be"):
        ControlLoop(arm, {"agentview": FakeCamera()}, StandInPolicy(), SafetyFilter(limits), rate_hz=0)


def test_the_loop_keeps_its_rate_with_a_fake_clock():
    t = [0.0]
    sleeps = []

    def sleep(dt):
        sleeps.append(dt)
        t[0] += dt

    limits = SafetyLimits(workspace_min=(-1, -1, 0), workspace_max=(1, 1, 1), stale_frame_timeout_s=1e9,
                          sync_tolerance_s=1e9)
    loop = ControlLoop(FakeArm(), {"agentview": FakeCamera()}, StandInPolicy(), SafetyFilter(limits), rate_hz=5.0,
                       max_steps=4, clock=lambda: t[0], sleep=sleep)
    result = loop.run()
    assert result.steps == 4 and result.overruns == 0
    np.testing.assert_allclose(sleeps, [0.2] * 4)


# ----------------------------------------------------------------------------------------------------------------
# recording
# ----------------------------------------------------------------------------------------------------------------


def moves(n, dz=0.01, gripper_at=None):
    out = []
    for i in range(n):
        out.append(TeleopCommand(delta_pos=np.array([0.005, 0.0, dz]), delta_rotvec=np.array([0.0, 0.0, 0.02]),
                                 gripper=1.0 if gripper_at is not None and i >= gripper_at else None))
    return out


START, STOP, DISCARD = (TeleopCommand(events=frozenset({e})) for e in ("start", "stop", "discard"))


def make_writer(root, sim):
    from raven.data import DatasetMeta, DatasetWriter

    return DatasetWriter(root, DatasetMeta(task="Lift", control_freq=5.0,
                                           camera_models={n: "pinhole" for n in sim.camera_names},
                                           robot_names=["robot0"]))


def test_recorder_writes_episodes_with_camera_parameters(hw, sim, tmp_path):
    from raven.data import EpisodeDataset, read_episode
    from raven.real.recorder import DemoRecorder
    from raven.real.teleop import ScriptedTeleop

    arm, cams = hw
    arm.commands.clear()
    script = ([START] + moves(5, gripper_at=3) + [STOP]
              + [START] + moves(3) + [DISCARD]
              + [START] + moves(4, dz=-0.01) + [TeleopCommand(events=frozenset({"success", "stop"}))])
    teleop = ScriptedTeleop(script, final=("quit",))
    writer = make_writer(tmp_path / "demos", sim)
    rec = DemoRecorder(arm, cams, teleop, writer, SafetyFilter(LIMITS), rate_hz=50.0, metadata={"operator": "test"})
    result = rec.run(num_episodes=2)
    assert result.reason == "done" and result.episodes == [0, 1] and result.discarded == 1 and arm.stopped
    ds = EpisodeDataset(tmp_path / "demos")
    assert len(ds) == 2
    files = sorted((tmp_path / "demos" / "episodes").iterdir())
    assert [f.name for f in files] == ["episode_000000.h5", "episode_000001.h5"]  # no temporary files left
    ep0, ep1 = read_episode(files[0]), read_episode(files[1])
    assert ep0.num_steps == 6 and ep1.num_steps == 5  # the stop step is recorded too
    assert ep0.metadata["operator"] == "test" and ep0.metadata["success"] is False and ep1.metadata["success"] is True
    wrist = ep0.cameras["robot0_eye_in_hand"]
    assert wrist.rgb.shape == (6, SIZE, SIZE, 3) and wrist.intrinsics.shape == (6, 3, 3)
    assert np.abs(np.diff(wrist.extrinsics, axis=0)).max() > 1e-3  # the wrist camera's pose of every step
    agent = ep0.cameras["agentview"]
    np.testing.assert_allclose(agent.extrinsics, np.broadcast_to(agent.extrinsics[0], agent.extrinsics.shape))
    # the recorded actions are the commanded (filtered) targets, gripper closing from step 3
    acts = ep0.actions["robot0"]
    np.testing.assert_array_equal(acts.gripper[:, 0], [-1, -1, -1, 1, 1, 1])
    sent = np.stack([c.pose.as_matrix().numpy()[:3, 3] for c in arm.commands[:6]])
    np.testing.assert_allclose(acts.target_pos, sent)
    steps = np.linalg.norm(np.diff(acts.target_pos, axis=0), axis=1)
    assert np.all(steps <= LIMITS.max_translation_per_step + 1e-9) and steps.max() > 0.005
    assert np.all(ep0.robots["robot0"].eef_pos[:, 2] > 0.8)


class InterruptingTeleop:
    """Scripted commands, then Ctrl-C in the middle of an episode."""

    def __init__(self, script, interrupt_after):
        self.script, self.n, self.limit = list(script), 0, interrupt_after

    def connect(self): pass
    def close(self): pass
    def __enter__(self): return self
    def __exit__(self, *a): pass

    def read(self):
        self.n += 1
        if self.n > self.limit:
            raise KeyboardInterrupt
        return self.script.pop(0) if self.script else TeleopCommand()


def test_an_interrupted_recording_keeps_the_finished_episodes(hw, sim, tmp_path):
    from raven.data import EpisodeDataset
    from raven.real.recorder import DemoRecorder

    arm, cams = hw
    script = [START] + moves(3) + [STOP] + [START] + moves(10)
    teleop = InterruptingTeleop(script, interrupt_after=9)
    writer = make_writer(tmp_path / "demos", sim)
    result = DemoRecorder(arm, cams, teleop, writer, SafetyFilter(LIMITS), rate_hz=50.0).run()
    assert result.reason == "interrupted" and result.episodes == [0] and result.discarded == 1 and arm.stopped
    assert len(EpisodeDataset(tmp_path / "demos")) == 1
    assert [p.name for p in (tmp_path / "demos" / "episodes").iterdir()] == ["episode_000000.h5"]


def test_a_stale_camera_drops_the_episode(hw, sim, tmp_path):
    from raven.real.recorder import DemoRecorder
    from raven.real.teleop import ScriptedTeleop

    arm, cams = hw
    limits = SafetyLimits(workspace_min=LIMITS.workspace_min, workspace_max=LIMITS.workspace_max,
                          stale_frame_timeout_s=0.2, sync_tolerance_s=10.0)
    cams["robot0_eye_in_hand"].stall()
    teleop = ScriptedTeleop([START] + moves(200), final=("stop",))
    result = DemoRecorder(arm, cams, teleop, make_writer(tmp_path / "d", sim), SafetyFilter(limits),
                          rate_hz=50.0).run()
    assert result.reason == "safety" and "robot0_eye_in_hand" in str(result.error)
    assert result.episodes == [] and result.discarded == 1
    assert list((tmp_path / "d" / "episodes").iterdir()) == []


# ----------------------------------------------------------------------------------------------------------------
# the scripts, end to end (each makes its own simulation)
# ----------------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory, sim):
    """A randomly initialised, small RavenPolicy checkpoint for the simulated cameras and arm."""
    from raven.checkpoint import save_model
    from raven.config import preset
    from raven.model import RavenModel

    obs = sim.obs
    cfg = preset("cpu-small")
    cfg.model.cameras = tuple(sim.camera_names)
    cfg.model.camera_models = ("pinhole",) * len(sim.camera_names)
    cfg.model.robots = ("robot0",)
    cfg.model.gripper_dims = (int(np.asarray(obs["robots"]["robot0"]["gripper"]).shape[0]),)
    shrink_raven(cfg)
    torch.manual_seed(0)
    model = RavenModel(cfg)
    path = tmp_path_factory.mktemp("ckpt")
    save_model(path, model.state_dict(), cfg)
    return path


def sim_config(tmp_path, **extra):
    cfg = yaml.safe_load((ROOT / "examples" / "raven" / "configs" / "ur5_sim.yaml").read_text())
    cfg["sim"].update(height=SIZE, width=SIZE)
    cfg["safety"].update(stale_frame_timeout_s=5.0, sync_tolerance_s=1.0)
    cfg.update(extra)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.mark.slow
def test_deploy_script_on_the_sim_backend(tmp_path, tiny_checkpoint, capsys):
    deploy = load_script("deploy")
    code = deploy.main(["--checkpoint", str(tiny_checkpoint), "--config", str(sim_config(tmp_path)),
                        "--max-steps", "3", "-v"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "max_steps: 3 steps" in out
    assert sum(line.startswith("step ") and "robot0: target" in line for line in out.splitlines()) == 3


@pytest.mark.slow
def test_record_script_on_the_sim_backend(tmp_path):
    from raven.data import EpisodeDataset

    record = load_script("record")
    dataset = tmp_path / "demos"
    cfg = sim_config(tmp_path, teleop={"type": "random", "steps": 4, "translation_step": 0.01})
    code = record.main(["--config", str(cfg), "--dataset", str(dataset), "--episodes", "2"])
    assert code == 0
    ds = EpisodeDataset(dataset)
    assert len(ds) == 2 and ds.meta["task"] == "Lift" and ds.meta["control_freq"] == 5.0
