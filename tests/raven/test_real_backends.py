"""Hardware backends without hardware: lazy imports, and the real libraries' APIs where they install.

- ``ur-rtde``: the UR5 backend runs against recording stand-ins of ``RTDEControlInterface`` /
  ``RTDEReceiveInterface``; every call it makes is checked against the *real* classes' method names and pybind
  signatures, and connecting to a host with no controller goes through the real library.
- ``pyrealsense2``: real frames and stream profiles come from a librealsense *software device* (no camera); the
  backend's ``rs.config`` calls and the no-device error go through the real library.
- OpenCV: the UVC backend reads a real video file through ``cv2.VideoCapture``.
- Robotiq: the URCap text protocol against a fake gripper server on 127.0.0.1.
"""

from __future__ import annotations

import os
import re
import socket
import socketserver
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from geotok.groups import SE3
from raven.real.calibration import CalibrationError, CameraCalibration
from raven.real.protocols import Arm, ArmCommand, Camera, FixedExtrinsics, HandEyeExtrinsics, Teleop, TeleopCommand
from raven.real.robotiq import RobotiqError, RobotiqGripper

ROOT = Path(__file__).resolve().parents[2]
TS = "2026-12-14T17:40:00+00:00"


def random_pose(rng, scale=0.3) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    m[:3, 3] = rng.normal(0, scale, 3)
    return m


def se3(m: np.ndarray) -> SE3:
    return SE3.from_matrix(torch.from_numpy(np.asarray(m, np.float64)))


# ================================================================================================================
# lazy imports
# ================================================================================================================

BLOCK = """
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split('.')[0] in ('rtde_control', 'rtde_receive', 'pyrealsense2', 'pyspacemouse'):
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
"""


def test_backends_import_without_hardware_libraries():
    code = BLOCK + """
import raven.real, raven.real.ur5, raven.real.realsense, raven.real.uvc, raven.real.robotiq, raven.real.teleop
import raven.real.control_loop, raven.real.recorder, raven.real.factory, raven.real.sim_backend
from raven.real.ur5 import UR5Arm
from raven.real.realsense import RealSenseCamera
from raven.real.teleop import SpaceMouseTeleop
arm = UR5Arm('192.0.2.1')                       # constructing needs no library
for obj, hint in ((arm, 'pip install ur-rtde'), (SpaceMouseTeleop(), 'pip install pyspacemouse')):
    try:
        obj.connect()
    except ImportError as e:
        assert hint in str(e), e
    else:
        raise AssertionError('connect should fail')
assert not any(m in sys.modules for m in ('rtde_control', 'pyrealsense2', 'pyspacemouse'))
print('ok')
"""
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{ROOT / 'examples' / 'raven'}")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr


# ================================================================================================================
# ur-rtde
# ================================================================================================================


def _signatures(method) -> list[list[tuple[str, str, bool]]]:
    """Parse the pybind11 signatures of a real method: [(name, type, has_default), ...] per overload, no self."""
    doc = method.__doc__ or ""
    name = method.__name__
    sigs = []
    for m in re.finditer(rf"{name}\(self: [\w.]+(?:, )?(.*?)\) -> ", doc):
        params = []
        for part in filter(None, re.split(r", (?=\w+: )", m.group(1))):
            pname, rest = part.split(": ", 1)
            params.append((pname, rest.split(" = ")[0], " = " in rest))
        sigs.append(params)
    return sigs


def _accepts(value, typ: str) -> bool:
    if typ == "float":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if typ == "bool":
        return isinstance(value, bool)
    if typ == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if typ == "str":
        return isinstance(value, str)
    if typ == "list[float]":
        return isinstance(value, list) and all(isinstance(v, float) for v in value)
    return True  # other types are not used by the backend


def check_real_call(cls, name: str, args: tuple, kwargs: dict) -> None:
    """The real pybind method ``cls.name`` accepts these arguments (count, keyword names, simple types)."""
    assert hasattr(cls, name), f"{cls.__name__} has no method {name!r}"
    sigs = _signatures(getattr(cls, name))
    assert sigs, f"cannot parse the signature of {cls.__name__}.{name}"
    for params in sigs:
        if len(args) > len(params):
            continue
        names = [p[0] for p in params]
        bound = dict(zip(names, args))
        if any(k in bound or k not in names for k in kwargs):
            continue
        bound.update(kwargs)
        if any(not has_default and pname not in bound for pname, _, has_default in params):
            continue
        if all(_accepts(bound[p], t) for p, t, _ in params if p in bound):
            return
    raise AssertionError(f"{cls.__name__}.{name}{args, kwargs} matches none of the real signatures {sigs}")


class Recorder:
    """Stands in for an ur-rtde interface: records calls, checks each against the real class."""

    def __init__(self, real_cls, host, returns=None):
        check_real_call_init(real_cls, (host,))
        self.real_cls, self.calls, self.returns = real_cls, [], returns or {}
        self.lock = threading.Lock()

    def __getattr__(self, name):
        if name.startswith("_") or name in ("real_cls", "calls", "returns", "lock"):
            raise AttributeError(name)

        def call(*args, **kwargs):
            check_real_call(self.real_cls, name, args, kwargs)
            with self.lock:
                self.calls.append((name, args, kwargs))
            value = self.returns.get(name)
            return value() if callable(value) else value

        return call

    def names(self):
        with self.lock:
            return [c[0] for c in self.calls]


def check_real_call_init(cls, args):
    doc = cls.__init__.__doc__
    m = re.search(r"__init__\(self: [\w.]+, (.*?)\) -> None", doc)
    params = re.split(r", (?=\w+: )", m.group(1))
    required = [p for p in params if " = " not in p]
    assert len(required) <= len(args) <= len(params), (cls.__name__, args, params)
    assert params[0].startswith("hostname: str") and isinstance(args[0], str)


@pytest.fixture
def rtde():
    control = pytest.importorskip("rtde_control", reason="ur-rtde is not installed")
    receive = pytest.importorskip("rtde_receive", reason="ur-rtde is not installed")
    return control, receive


def make_fake_rtde(control_mod, receive_mod, tcp_base: np.ndarray):
    from raven.real.ur5 import pose_to_rtde

    made = {}

    class Control:
        def __new__(cls, host, *a):
            made["control"] = Recorder(control_mod.RTDEControlInterface, host, {"servoL": True, "servoStop": True,
                                                                                "moveL": True})
            return made["control"]

    class Receive:
        def __new__(cls, host, *a):
            made["receive"] = Recorder(receive_mod.RTDEReceiveInterface, host,
                                       {"getActualTCPPose": lambda: pose_to_rtde(se3(tcp_base))})
            return made["receive"]

    class ControlModule:
        RTDEControlInterface = Control

    class ReceiveModule:
        RTDEReceiveInterface = Receive

    return (ControlModule, ReceiveModule), made


def test_ur5_frames_and_calls_match_the_real_api(rtde):
    from raven.real.ur5 import UR5Arm, rtde_to_pose

    rng = np.random.default_rng(0)
    base_to_world, tcp_base = random_pose(rng, 1.0), random_pose(rng)
    modules, made = make_fake_rtde(*rtde, tcp_base)
    arm = UR5Arm("192.0.2.1", base_to_world=base_to_world, stream_hz=None, command_period=0.2,
                 rtde_modules=modules)
    assert isinstance(arm, Arm)
    with arm:
        st = arm.read_state()
        np.testing.assert_allclose(st.matrix, base_to_world @ tcp_base, atol=1e-12)
        target_world = base_to_world @ random_pose(rng)
        arm.command(ArmCommand(se3(target_world), 1.0))
        name, args, _ = made["control"].calls[-1]
        assert name == "servoL" and args[3] == pytest.approx(0.2) and args[4:] == (0.1, 300.0)
        # the pose sent is the target in the base frame, as x, y, z + rotation vector
        sent = rtde_to_pose(args[0]).as_matrix().numpy()
        np.testing.assert_allclose(sent, np.linalg.inv(base_to_world) @ target_world, atol=1e-12)
        arm.move_to(se3(target_world))
        assert made["control"].names()[-1] == "moveL"
    names = made["control"].names()
    assert names[-3:] == ["servoStop", "stopScript", "disconnect"]  # close() stops, then ends the RTDE script
    assert made["receive"].names()[-1] == "disconnect"


def test_ur5_stream_interpolates_and_stops(rtde):
    from raven.real.ur5 import UR5Arm, rtde_to_pose

    start = np.eye(4)
    start[:3, 3] = [0.4, 0.0, 0.3]
    modules, made = make_fake_rtde(*rtde, start)
    arm = UR5Arm("192.0.2.1", stream_hz=200, command_period=0.2, rtde_modules=modules)
    arm.connect()
    goal = start.copy()
    goal[:3, 3] += [0.02, 0.0, 0.0]
    goal[:3, :3] = Rotation.from_rotvec([0, 0, 0.1]).as_matrix()
    arm.command(ArmCommand(se3(goal), -1.0))
    time.sleep(0.5)
    arm.stop()
    n_after_stop = len(made["control"].calls)
    time.sleep(0.05)
    calls = made["control"].calls
    assert len(calls) == n_after_stop  # nothing is streamed after stop()
    assert calls[-1][0] == "servoStop"
    servo = [rtde_to_pose(c[1][0]).as_matrix().numpy() for c in calls if c[0] == "servoL"]
    assert len(servo) > 20  # ~200 Hz for 0.5 s
    xs = np.array([s[0, 3] for s in servo])
    assert np.all(np.diff(xs) >= -1e-12)  # monotone from the start towards the goal
    assert xs[0] < 0.4 + 0.01 and xs[-1] == pytest.approx(0.42, abs=1e-9)
    np.testing.assert_allclose(servo[-1], goal, atol=1e-9)
    assert all(c[1][3] == pytest.approx(1 / 200) for c in calls if c[0] == "servoL")
    arm.close()


def test_ur5_closes_rtde_when_the_gripper_fails(rtde):
    from raven.real.ur5 import UR5Arm

    modules, made = make_fake_rtde(*rtde, np.eye(4))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    arm = UR5Arm("192.0.2.1", gripper=RobotiqGripper("127.0.0.1", port, timeout=0.5), rtde_modules=modules)
    with pytest.raises(ConnectionError, match="Robotiq URCap"):
        arm.connect()
    assert made["control"].names()[-2:] == ["stopScript", "disconnect"] and arm.control is None


def test_ur5_connection_errors_are_clear(rtde):
    from raven.real.ur5 import UR5Arm

    with socket.socket() as s:  # a local port with no controller behind it: the real library fails to connect
        s.bind(("127.0.0.1", 0))
    arm = UR5Arm("127.0.0.1")
    with pytest.raises(ConnectionError, match="cannot connect to the UR controller at 127.0.0.1"):
        arm.connect()
    arm.stop()  # safe when not connected
    arm.close()
    with pytest.raises(RuntimeError, match="not connected"):
        arm.read_state()
    with pytest.raises(ValueError, match="lookahead_time must be in"):
        UR5Arm("h", lookahead_time=0.5)
    with pytest.raises(ValueError, match="gain must be in"):
        UR5Arm("h", gain=50)


def test_rtde_pose_conversion_round_trip():
    from raven.real.ur5 import pose_to_rtde, rtde_to_pose

    rng = np.random.default_rng(1)
    for _ in range(20):
        m = random_pose(rng)
        np.testing.assert_allclose(rtde_to_pose(pose_to_rtde(se3(m))).as_matrix().numpy(), m, atol=1e-12)
    assert pose_to_rtde(se3(np.eye(4))) == [0.0] * 6
    with pytest.raises(ValueError, match="6 finite numbers"):
        rtde_to_pose([0, 0, 0])


# ================================================================================================================
# Robotiq over a fake URCap server
# ================================================================================================================


class FakeGripper(socketserver.ThreadingTCPServer):
    allow_reuse_address = True
    daemon_threads = True

    def __init__(self, newline=True):
        self.reg = {"ACT": 0, "GTO": 0, "POS": 37, "PRE": 0, "SPE": 0, "FOR": 0, "STA": 0, "OBJ": 0, "FLT": 0,
                    "ATR": 0}
        self.newline = newline
        self.log: list[str] = []
        self.activated_at: float | None = None
        super().__init__(("127.0.0.1", 0), self.Handler)

    def update(self):
        r = self.reg
        if r["ACT"] == 1 and self.activated_at is not None and time.monotonic() - self.activated_at > 0.05:
            r["STA"] = 3
        if r["GTO"] == 1 and r["STA"] == 3:
            r["POS"] = r["PRE"]  # moves instantly
            r["OBJ"] = 3

    class Handler(socketserver.StreamRequestHandler):
        def handle(self):
            srv = self.server
            for raw in self.rfile:
                line = raw.decode().strip()
                srv.log.append(line)
                parts = line.split()
                srv.update()
                if parts[0] == "SET":
                    for k, v in zip(parts[1::2], parts[2::2]):
                        v = int(v)
                        if k == "POS":
                            srv.reg["PRE"] = v
                        elif k == "ACT":
                            srv.reg["ACT"] = v
                            srv.reg["STA"] = 1 if v else 0
                            srv.activated_at = time.monotonic() if v else None
                        else:
                            srv.reg[k] = v
                    reply = "ack"
                elif parts[0] == "GET":
                    reply = f"{parts[1]} {srv.reg[parts[1]]}"
                else:
                    reply = "?"
                self.wfile.write((reply + ("\n" if srv.newline else "")).encode())
                self.wfile.flush()


@pytest.fixture(params=[True, False], ids=["newline", "no-newline"])
def fake_gripper(request):
    srv = FakeGripper(newline=request.param)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    yield srv
    srv.shutdown()
    srv.server_close()


def test_robotiq_protocol(fake_gripper):
    host, port = fake_gripper.server_address
    with RobotiqGripper(host, port, speed=200, force=50) as g:
        assert not g.is_active()
        g.activate(timeout=2.0, poll=0.01)
        assert g.is_active()
        assert "SET ACT 1" in fake_gripper.log
        assert g.get_position() == 37
        assert g.move(128) == 128
        assert fake_gripper.log[-1] == "SET POS 128 SPE 200 FOR 50 GTO 1"
        assert g.get_position() == 128
        assert g.command(1.0) == 255 and g.normalized_position() == 1.0
        assert g.command(-1.0) == 0 and g.normalized_position() == -1.0
        assert g.move_and_wait(100) == 3
        g.stop()
        assert fake_gripper.log[-1] == "SET GTO 0"
        with pytest.raises(ValueError, match="position must be in"):
            g.move(300)
        with pytest.raises(ValueError, match="three capital letters"):
            g.get("pos")
    with pytest.raises(RobotiqError, match="not connected"):
        g.get_position()


def test_robotiq_normalisation_and_errors():
    g = RobotiqGripper("127.0.0.1", 1, open_position=10, closed_position=210)
    assert g.to_register(-1) == 10 and g.to_register(1) == 210 and g.to_register(0) == 110
    assert g.to_register(5) == 210 and g.from_register(110) == 0.0
    with pytest.raises(ValueError, match="open_position"):
        RobotiqGripper("h", open_position=200, closed_position=100)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConnectionError, match=f"Robotiq URCap at 127.0.0.1:{port}"):
        RobotiqGripper("127.0.0.1", port, timeout=0.5).connect()


def test_robotiq_bad_reply_is_an_error():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)

    def serve():
        conn, _ = srv.accept()
        conn.recv(100)
        conn.sendall(b"nak\n")
        conn.recv(100)
        conn.sendall(b"POS xyz\n")
        conn.recv(100)
        conn.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    g = RobotiqGripper("127.0.0.1", srv.getsockname()[1], timeout=1.0)
    g.connect()
    with pytest.raises(RobotiqError, match="answered 'nak'"):
        g.set(GTO=1)
    with pytest.raises(RobotiqError, match="answered 'POS xyz'"):
        g.get("POS")
    with pytest.raises(RobotiqError, match="closed the connection"):
        g.get("POS")
    t.join(2)
    srv.close()


# ================================================================================================================
# pyrealsense2 (software device: real frames and profiles without a camera)
# ================================================================================================================


@pytest.fixture
def rs():
    return pytest.importorskip("pyrealsense2", reason="pyrealsense2 is not installed")


class SoftwareColorStream:
    """A librealsense software device with one RGB8 colour stream."""

    def __init__(self, rs, width, height, fx=300.0, fy=301.0, ppx=None, ppy=None, model=None, coeffs=(0,) * 5):
        self.rs = rs
        self.dev = rs.software_device()
        self.sensor = self.dev.add_sensor("Color")
        intr = rs.intrinsics()
        intr.width, intr.height, intr.fx, intr.fy = width, height, fx, fy
        intr.ppx = (width - 1) / 2 if ppx is None else ppx
        intr.ppy = (height - 1) / 2 if ppy is None else ppy
        intr.model = rs.distortion.none if model is None else model
        intr.coeffs = list(coeffs)
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp = rs.stream.color, 0, 0, width, height, 30, 3
        vs.fmt, vs.intrinsics = rs.format.rgb8, intr
        self.profile = self.sensor.add_video_stream(vs)
        self.queue = rs.frame_queue(2, True)
        self.sensor.open(self.profile)
        self.sensor.start(self.queue)
        self.width, self.height, self.count = width, height, 0

    def push(self, image):
        f = self.rs.software_video_frame()
        f.pixels, f.bpp, f.stride = image, 3, self.width * 3
        f.timestamp, f.domain = time.time() * 1000, self.rs.timestamp_domain.system_time
        f.frame_number, f.profile = self.count, self.profile.as_video_stream_profile()
        self.count += 1
        self.sensor.on_video_frame(f)

    def close(self):
        self.sensor.stop()
        self.sensor.close()


class SoftwarePipeline:
    """The pipeline surface the backend uses, over the software device's real frames and profile."""

    def __init__(self, stream: SoftwareColorStream):
        self.stream, self.configs, self.stopped = stream, [], False

    def start(self, config):
        self.configs.append(config)
        stream = self.stream

        class Profile:
            def get_stream(self, kind):
                assert kind == stream.rs.stream.color
                return stream.profile

        return Profile()

    def wait_for_frames(self, timeout_ms):
        frame = self.stream.queue.wait_for_frame(timeout_ms)

        class Frames:
            def get_color_frame(self):
                return frame.as_video_frame()

        return Frames()

    def stop(self):
        self.stopped = True


def calibration(model="pinhole", size=(64, 48), distortion=(), **kw):
    w, h = size
    k = np.array([[300.0, 0, (w - 1) / 2], [0, 301.0, (h - 1) / 2], [0, 0, 1]])
    args = dict(extrinsics=np.eye(4)) if "hand_eye" not in kw else {}
    args.update(kw)
    return CameraCalibration(name="cam", model=model, image_size=size, intrinsics=k, distortion=distortion,
                             timestamp=TS, **args)


def test_realsense_intrinsics_from_the_real_type(rs):
    from raven.real.realsense import intrinsics_from_realsense

    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = 640, 480, 610.5, 609.25, 321.0, 239.5
    intr.model, intr.coeffs = rs.distortion.brown_conrady, [0.1, -0.05, 0.001, 0.002, 0.01]
    p = intrinsics_from_realsense(intr)
    assert p["model"] == "pinhole" and p["image_size"] == (640, 480)
    np.testing.assert_allclose(p["intrinsics"], [[610.5, 0, 321.0], [0, 609.25, 239.5], [0, 0, 1]])
    np.testing.assert_allclose(p["distortion"], [0.1, -0.05, 0.001, 0.002, 0.01], rtol=1e-6)
    intr.model, intr.coeffs = rs.distortion.kannala_brandt4, [0.01, -0.02, 0.003, -0.001, 0.0]
    p = intrinsics_from_realsense(intr)
    assert p["model"] == "fisheye" and p["distortion"].shape == (4,)
    intr.model, intr.coeffs = rs.distortion.inverse_brown_conrady, [0.0] * 5
    assert intrinsics_from_realsense(intr)["model"] == "pinhole"  # zero coefficients: an undistorted stream
    intr.coeffs = [0.1, 0, 0, 0, 0]
    with pytest.raises(CalibrationError, match="inverse_brown_conrady"):
        intrinsics_from_realsense(intr)


@pytest.mark.parametrize("source", ["calibration", "device"])
def test_realsense_camera_on_real_frames(rs, source):
    from raven.real.realsense import RealSenseCamera

    stream = SoftwareColorStream(rs, 64, 48)
    image = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    stop = threading.Event()

    def feed():
        while not stop.is_set():
            stream.push(image)
            time.sleep(0.01)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    ext = np.eye(4)
    ext[:3, 3] = [1, 2, 3]
    pipe = SoftwarePipeline(stream)
    cam = RealSenseCamera("agentview", calibration(), FixedExtrinsics(ext), serial="123", intrinsics=source,
                          pipeline=pipe)
    try:
        assert isinstance(cam, Camera)
        with cam:
            f1 = cam.grab()
            deadline = time.monotonic() + 5.0
            while (f2 := cam.grab()).index == f1.index and time.monotonic() < deadline:
                time.sleep(0.01)
        assert pipe.stopped and isinstance(pipe.configs[0], rs.config)  # a real rs.config was filled in
        np.testing.assert_array_equal(f1.rgb, image)
        assert f2.index > f1.index and f2.timestamp > f1.timestamp
        assert abs(time.monotonic() - f2.timestamp) < 1.0  # host monotonic clock
        np.testing.assert_array_equal(f1.extrinsics, ext)
        assert f1.model == "pinhole" and f1.distortion is None
        expected_fy = 301.0
        assert f1.intrinsics[1, 1] == pytest.approx(expected_fy)
        assert device_params_ok(cam)
    finally:
        stop.set()
        feeder.join(1)
        stream.close()


def device_params_ok(cam) -> bool:
    p = cam.device_parameters
    return p["image_size"] == (64, 48) and p["intrinsics"][0, 0] == pytest.approx(300.0)


def test_realsense_resolution_mismatch_and_no_device(rs):
    from raven.real.realsense import RealSenseCamera

    stream = SoftwareColorStream(rs, 64, 48)
    try:
        cam = RealSenseCamera("agentview", calibration(size=(640, 480)), FixedExtrinsics(np.eye(4)),
                              pipeline=SoftwarePipeline(stream))
        with pytest.raises(CalibrationError, match="delivers 64x48 images but its calibration is for 640x480"):
            cam.connect()
    finally:
        stream.close()
    # the real pipeline, no camera attached: a clear error (serial number and mode in the message)
    cam = RealSenseCamera("agentview", calibration(size=(640, 480)), FixedExtrinsics(np.eye(4)), serial="000")
    message = r"RealSense camera .agentview. \(serial 000\) at 640x480 RGB8.*devices: none"
    with pytest.raises(ConnectionError, match=message):
        cam.connect()


# ================================================================================================================
# UVC / OpenCV on a real video file
# ================================================================================================================


def write_video(path: Path, frames: list[np.ndarray], fps=30.0) -> None:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened()
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()


def test_uvc_camera_fisheye_on_a_video_file(tmp_path):
    from raven.real.uvc import UVCCamera

    frames = []
    for i in range(60):
        f = np.zeros((48, 64, 3), np.uint8)
        f[..., 0] = 200  # red in RGB
        f[:, : i % 64, 2] = 100
        frames.append(f)
    video = tmp_path / "gopro.avi"
    write_video(video, frames)
    hand_eye = random_pose(np.random.default_rng(2), 0.05)
    cal = calibration("fisheye", distortion=[0.05, -0.02, 0.01, -0.003], hand_eye=hand_eye)
    tcp = random_pose(np.random.default_rng(3))
    ext = HandEyeExtrinsics(lambda: se3(tcp), cal.hand_eye)
    cam = UVCCamera("robot0_eye_in_hand", cal, ext, device=str(video), fourcc=None)
    with cam:
        time.sleep(0.1)
        frame = cam.grab()
    assert type(cam.camera_model).__name__ == "FisheyeCamera"
    assert frame.rgb.shape == (48, 64, 3) and frame.model == "fisheye"
    assert abs(int(frame.rgb[..., 0].mean()) - 200) < 10 and frame.rgb[..., 1].mean() < 10  # RGB, not BGR
    np.testing.assert_allclose(frame.distortion, [0.05, -0.02, 0.01, -0.003])
    np.testing.assert_allclose(frame.extrinsics, tcp @ cal.hand_eye, atol=1e-12)  # the wrist camera follows the arm
    obs = frame.to_obs()
    assert set(obs) == {"rgb", "intrinsics", "extrinsics", "model", "distortion"}
    model = frame.camera_model()  # the library's fisheye model of this very frame
    assert type(model).__name__ == "FisheyeCamera" and model.image_size == (48, 64)


def test_uvc_camera_errors(tmp_path):
    from raven.real.uvc import UVCCamera

    video = tmp_path / "v.avi"
    write_video(video, [np.zeros((48, 64, 3), np.uint8)] * 5)
    wrong = calibration(size=(128, 96))
    with pytest.raises(CalibrationError, match="delivers 64x48 images but its calibration is for 128x96"):
        UVCCamera("cam", wrong, FixedExtrinsics(np.eye(4)), device=str(video), fourcc=None).connect()
    with pytest.raises(ConnectionError, match="cannot open camera 'cam'"):
        UVCCamera("cam", calibration(), FixedExtrinsics(np.eye(4)), device=str(tmp_path / "none.avi")).connect()
    with pytest.raises(ValueError, match="fourcc must be a 4-character code"):
        UVCCamera("cam", calibration(), FixedExtrinsics(np.eye(4)), fourcc="MJPEG")
    with pytest.raises(RuntimeError, match="not connected"):
        UVCCamera("cam", calibration(), FixedExtrinsics(np.eye(4))).grab()


def test_uvc_undistorts_a_distorted_pinhole(tmp_path):
    from raven.real.uvc import UVCCamera

    rng = np.random.default_rng(4)
    img = cv2.resize(rng.integers(0, 255, (12, 16, 3), dtype=np.uint8), (64, 48), interpolation=cv2.INTER_NEAREST)
    video = tmp_path / "v.avi"
    write_video(video, [img] * 10)
    cal = calibration(distortion=[-0.3, 0.1, 0.0, 0.0, 0.0])
    with UVCCamera("cam", cal, FixedExtrinsics(np.eye(4)), device=str(video), fourcc=None) as cam:
        frame = cam.grab()
    plain = cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_RGB2BGR), cv2.COLOR_BGR2RGB)
    assert frame.model == "pinhole" and frame.distortion is None
    assert np.abs(frame.rgb.astype(int) - plain).mean() > 1.0  # the image was remapped


# ================================================================================================================
# teleoperation devices
# ================================================================================================================


def test_keyboard_teleop_through_a_pipe():
    from raven.real.teleop import KeyboardTeleop

    r, w = os.pipe()
    with os.fdopen(r, "r") as reader, os.fdopen(w, "w") as writer:
        kb = KeyboardTeleop(reader, translation_step=0.01, rotation_step=0.1)
        assert isinstance(kb, Teleop)
        with kb:
            assert kb.read().events == frozenset() and not kb.read().delta_pos.any()
            writer.write("\nwwaru ")
            writer.flush()
            cmd = kb.read()
            np.testing.assert_allclose(cmd.delta_pos, [0.02, 0.01, 0.01])
            np.testing.assert_allclose(cmd.delta_rotvec, [0.0, 0.0, 0.1])
            assert cmd.gripper == 1.0 and cmd.events == {"start"}
            writer.write("s" * 20 + "\ny")
            writer.flush()
            cmd = kb.read()
            np.testing.assert_allclose(cmd.delta_pos, [-0.06, 0, 0])  # capped at max_steps_per_read
            assert cmd.events == {"stop", "success"} and cmd.gripper is None
            writer.write(" xq")
            writer.flush()
            cmd = kb.read()
            assert cmd.gripper == -1.0 and cmd.events == {"discard", "quit"}


class FakeSpaceMouseModule:
    def __init__(self, states):
        self.states, self.opened, self.closed = list(states), False, False

    def open(self):
        self.opened = True
        return object()

    def read(self):
        return self.states.pop(0)

    def close(self):
        self.closed = True


class SMState:
    def __init__(self, x=0.0, y=0.0, z=0.0, roll=0.0, pitch=0.0, yaw=0.0, buttons=(0, 0)):
        self.t, self.x, self.y, self.z, self.roll, self.pitch, self.yaw = 0.0, x, y, z, roll, pitch, yaw
        self.buttons = list(buttons)


def test_spacemouse_teleop_with_the_pyspacemouse_interface():
    from raven.real.teleop import SpaceMouseTeleop

    mod = FakeSpaceMouseModule([SMState(x=1.0, y=0.02, yaw=-0.5), SMState(buttons=(1, 0)), SMState(buttons=(1, 0)),
                                SMState(buttons=(0, 1))])
    flip = np.diag([-1.0, -1.0, 1.0])  # an operator facing the robot
    with SpaceMouseTeleop(translation_scale=0.02, rotation_scale=0.1, device_to_world=flip, module=mod) as sm:
        c = sm.read()
        np.testing.assert_allclose(c.delta_pos, [-0.02, 0.0, 0.0])  # y below the deadzone
        np.testing.assert_allclose(c.delta_rotvec, [0.0, 0.0, -0.05])
        assert sm.read().gripper == 1.0
        assert sm.read().gripper is None  # held, not pressed again
        assert sm.read().events == {"start"}
    assert mod.opened and mod.closed
    with pytest.raises(ValueError, match="device_to_world must be a"):
        SpaceMouseTeleop(device_to_world=np.ones((3, 3)))


def test_leader_arm_and_combined_teleop():
    from raven.real.teleop import CombinedTeleop, LeaderArmTeleop, ScriptedTeleop, apply_teleop

    rng = np.random.default_rng(5)
    leader_tcp, base = random_pose(rng), random_pose(rng)

    class Leader:
        connected = False

        def connect(self):
            self.connected = True

        def close(self):
            self.connected = False

        def read_tcp_pose(self):
            return leader_tcp

        def read_gripper(self):
            return 0.7

    events = ScriptedTeleop([TeleopCommand(events=frozenset({"start"}))])
    t = LeaderArmTeleop(Leader(), base, events=events)
    with t:
        c = t.read()
    np.testing.assert_allclose(c.absolute_pose.as_matrix().numpy(), base @ leader_tcp, atol=1e-12)
    assert c.gripper == 0.7 and c.events == {"start"}
    new, g = apply_teleop(c, SE3.identity(dtype=torch.float64), -1.0)
    np.testing.assert_allclose(new.as_matrix().numpy(), base @ leader_tcp, atol=1e-12)
    # delta commands rotate about the target's own position, in the world frame
    start = random_pose(rng)
    delta = TeleopCommand(delta_pos=np.array([0.0, 0.0, 0.01]), delta_rotvec=np.array([0.0, 0.0, 0.2]))
    moved, g = apply_teleop(delta, se3(start), 0.3)
    m = moved.as_matrix().numpy()
    np.testing.assert_allclose(m[:3, 3], start[:3, 3] + [0, 0, 0.01], atol=1e-12)
    np.testing.assert_allclose(m[:3, :3], Rotation.from_rotvec([0, 0, 0.2]).as_matrix() @ start[:3, :3], atol=1e-12)
    assert g == 0.3
    both = CombinedTeleop(ScriptedTeleop([delta]), ScriptedTeleop([TeleopCommand(events=frozenset({"stop"}))]))
    with both:
        c = both.read()
    assert c.events == {"stop"} and c.delta_pos[2] == 0.01
    with pytest.raises(TypeError, match="must implement LeaderArm"):
        LeaderArmTeleop(object())


# ================================================================================================================
# config files
# ================================================================================================================


@pytest.mark.parametrize("name", ["ur5_real.yaml", "ur5_sim.yaml"])
def test_shipped_configs_are_valid(name):
    from raven.real.config import load_config

    cfg = load_config(ROOT / "examples" / "raven" / "configs" / name)
    assert cfg.rate_hz == 5 and cfg.n_action_steps == 8
    if cfg.backend == "real":
        assert cfg.cameras["agentview"].type == "realsense" and cfg.cameras["robot0_eye_in_hand"].type == "uvc"
        assert cfg.calibration_path == ROOT / "examples" / "raven" / "configs" / "calibration.yaml"
    else:
        assert cfg.sim.robot == "UR5e"


@pytest.mark.parametrize(
    "patch, message",
    [
        ({"rate_hz": 0}, "rate_hz: expected a positive value"),
        ({"robot": {"host": ""}}, "robot.host: the real backend needs"),
        ({"robot": {"host": "h", "gian": 3}}, r"robot: unknown keys \['gian'\]"),
        ({"cameras": {"a": {"type": "webcam"}}}, r"cameras.a.type: expected one of \['realsense', 'uvc'\]"),
        ({"cameras": {"a": {"type": "uvc", "intrinsics": "device"}}}, "a UVC camera has no factory intrinsics"),
        ({"safety": {"max_translation_per_stp": 0.1}}, r"safety: unknown keys \['max_translation_per_stp'\]"),
        ({"safety": {"workspace_min": [0, 0, 1], "workspace_max": [1, 1, 0]}}, "safety: workspace_min must be below"),
        ({"safety": {"stale_frame_timeout_s": 0.1}}, "must be at least one control period"),
        ({"calibration": None}, "calibration: the real backend needs a calibration file"),
        ({"backend": "hardware"}, r"backend: expected one of \['real', 'sim'\]"),
        ({"gripper": {"force": 300}}, r"gripper.force: expected 0..255"),
    ],
)
def test_config_errors_name_the_key(tmp_path, patch, message):
    import yaml

    from raven.real.config import ConfigError, load_config

    base = {"backend": "real", "calibration": "c.yaml", "robot": {"host": "10.0.0.2"},
            "cameras": {"agentview": {"type": "realsense"}}}
    base.update(patch)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(base))
    with pytest.raises(ConfigError, match=message):
        load_config(path)
