"""Calibration file format (round trip, validation) and the OpenCV helpers, on synthetic images of known cameras.

The synthetic images are rendered exactly: for every pixel the camera's ray (OpenCV's own ``undistortPoints`` /
``fisheye.undistortPoints``, so the lens model is OpenCV's) is intersected with the board plane and the board's
texture is sampled there (2x supersampled). A calibration then has to recover the camera that rendered them.
"""

from __future__ import annotations

import functools
import json

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geotok.groups import SE3
from geotok.testing import assert_equivariant, assert_invariant
from geotok.testing import strategies as gst
from raven.real.calibrate import (
    Undistorter,
    board_pose,
    calibrate_eye_to_hand,
    calibrate_hand_eye,
    calibrate_intrinsics,
    calibrate_intrinsics_charuco,
    checkerboard_points,
    detect_charuco,
    detect_checkerboard,
    fixed_camera_extrinsics,
    make_charuco_board,
)
from raven.real.calibration import Calibration, CalibrationError, CameraCalibration, check_fisheye_monotonic

TS = "2026-12-14T17:40:00+00:00"
K_PIN = np.array([[520.0, 0.0, 318.7], [0.0, 515.0, 241.2], [0.0, 0.0, 1.0]])
K_FISH = np.array([[300.0, 0.0, 319.2], [0.0, 300.0, 240.3], [0.0, 0.0, 1.0]])
D_PIN = np.array([-0.12, 0.05, 0.001, -0.0005, 0.0])
D_FISH = np.array([0.05, -0.02, 0.01, -0.003])
SIZE = (640, 480)
PATTERN = (8, 6)
SQUARE = 0.03


# ----------------------------------------------------------------------------------------------------------------
# synthetic images
# ----------------------------------------------------------------------------------------------------------------


def checkerboard_texture(pattern=PATTERN, square=SQUARE, ppm=2000.0):
    """A checkerboard with a one-square white margin; returns (texture, board origin in texture px, px per m)."""
    cols, rows = pattern
    sq = int(round(square * ppm))
    nx, ny, margin = cols + 1, rows + 1, 1
    tex = np.full(((ny + 2 * margin) * sq, (nx + 2 * margin) * sq), 255, np.uint8)
    for j in range(ny):
        for i in range(nx):
            if (i + j) % 2 == 0:
                tex[(j + margin) * sq : (j + margin + 1) * sq, (i + margin) * sq : (i + margin + 1) * sq] = 0
    # the first inner corner (the board frame's origin) sits at the edge between texture pixels
    return tex, (margin + 1) * sq - 0.5, sq / square


@functools.lru_cache(maxsize=8)
def _pixel_rays(model, k_bytes, d_bytes, size, ss):
    """Camera-frame rays (z = 1) through the sub-pixel centres of an image, from OpenCV's lens models."""
    K = np.frombuffer(k_bytes).reshape(3, 3)
    dist = np.frombuffer(d_bytes)
    w, h = size
    u, v = np.meshgrid((np.arange(w * ss) + 0.5) / ss - 0.5, (np.arange(h * ss) + 0.5) / ss - 0.5)
    pts = np.stack([u, v], -1).reshape(-1, 1, 2).astype(np.float64)
    if model == "pinhole":
        n = cv2.undistortPoints(pts, K, dist).reshape(-1, 2)
    else:
        n = cv2.fisheye.undistortPoints(pts, K, dist).reshape(-1, 2)
    return np.concatenate([n, np.ones((n.shape[0], 1))], 1)


def render(tex, origin_px, ppm, K, dist, model, board_to_camera, size=SIZE, ss=2):
    """Exact rendering of a planar textured board (z = 0 in its frame) seen by a pinhole or fisheye camera."""
    w, h = size
    d = _pixel_rays(model, np.asarray(K, np.float64).tobytes(), np.asarray(dist, np.float64).tobytes(), size, ss)
    r, t = board_to_camera[:3, :3], board_to_camera[:3, 3]
    o = -r.T @ t
    db = d @ r
    lam = -o[2] / db[:, 2]
    p = o[None, :2] + lam[:, None] * db[:, :2]
    mx = (p[:, 0] * ppm + origin_px).reshape(h * ss, w * ss).astype(np.float32)
    my = (p[:, 1] * ppm + origin_px).reshape(h * ss, w * ss).astype(np.float32)
    mx[(lam <= 0).reshape(h * ss, w * ss)] = -1e6
    img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=128)
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    return np.repeat(img[..., None], 3, 2)


def look_at_board(rng, center, distance, spread=0.0):
    """Board-to-camera for a camera looking at ``center`` (board frame) from a random tilted direction.

    ``spread`` (radians) turns the camera away from the centre, so the board lands off the image centre.
    """
    tilt, az = rng.uniform(0.0, 0.6), rng.uniform(0.0, 2 * np.pi)
    direction = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    cam = center + direction * rng.uniform(*distance) + rng.normal(0.0, 0.02, 3)
    z = (center - cam) / np.linalg.norm(center - cam)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    c2b = np.eye(4)
    c2b[:3, :3] = np.stack([x, np.cross(z, x), z], 1) @ Rotation.from_rotvec(
        [rng.uniform(-spread, spread), rng.uniform(-spread, spread), rng.uniform(-0.3, 0.3)]).as_matrix()
    c2b[:3, 3] = cam
    return np.linalg.inv(c2b)


def board_center(pattern=PATTERN, square=SQUARE):
    return np.array([(pattern[0] - 1) * square / 2, (pattern[1] - 1) * square / 2, 0.0])


def random_transform(rng, scale=0.3):
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    m[:3, 3] = rng.normal(0.0, scale, 3)
    return m


def projection_error(K1, d1, K2, d2, model, size=SIZE, region=None):
    """Largest pixel distance between two lens models, over a pixel grid (inside the polygon ``region`` if given).

    A calibration only constrains the lens where the boards were seen: pass the convex hull of the detections.
    """
    w, h = size
    u, v = np.meshgrid(np.linspace(0, w - 1, 48), np.linspace(0, h - 1, 36))
    pts = np.stack([u, v], -1).reshape(-1, 2)
    if region is not None:
        pts = pts[[cv2.pointPolygonTest(region, (float(a), float(b)), False) >= 0 for a, b in pts]]
    pts = pts.reshape(-1, 1, 2).astype(np.float64)
    if model == "pinhole":
        n = cv2.undistortPoints(pts, K1, d1).reshape(-1, 2)
        rays = np.concatenate([n, np.ones((n.shape[0], 1))], 1)
        back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K2, d2)
    else:
        n = cv2.fisheye.undistortPoints(pts, K1, d1).reshape(-1, 1, 2)
        rays = np.concatenate([n, np.ones((n.shape[0], 1, 1))], 2)
        back, _ = cv2.fisheye.projectPoints(rays, np.zeros(3), np.zeros(3), K2, d2)
    return float(np.abs(back.reshape(-1, 2) - pts.reshape(-1, 2)).max())


# ----------------------------------------------------------------------------------------------------------------
# the file format
# ----------------------------------------------------------------------------------------------------------------


def make_calibration(rng=None):
    rng = rng or np.random.default_rng(0)
    fixed = CameraCalibration(
        name="agentview", model="pinhole", image_size=SIZE, intrinsics=K_PIN, distortion=D_PIN,
        extrinsics=random_transform(rng), timestamp=TS, reprojection_error_px=0.2,
    )
    wrist = CameraCalibration(
        name="wrist", model="fisheye", image_size=SIZE, intrinsics=K_FISH, distortion=D_FISH,
        hand_eye=random_transform(rng, 0.05), robot="robot0", timestamp=TS,
    )
    return Calibration(cameras={"agentview": fixed, "wrist": wrist}, base_to_world={"robot0": random_transform(rng)},
                       timestamp=TS)


def assert_same(a: Calibration, b: Calibration) -> None:
    assert a.timestamp == b.timestamp and sorted(a.cameras) == sorted(b.cameras)
    for name, ca in a.cameras.items():
        cb = b.cameras[name]
        assert (ca.model, ca.image_size, ca.mount, ca.robot, ca.timestamp) == (
            cb.model, cb.image_size, cb.mount, cb.robot, cb.timestamp)
        np.testing.assert_array_equal(ca.intrinsics, cb.intrinsics)
        np.testing.assert_array_equal(ca.distortion, cb.distortion)
        for key in ("extrinsics", "hand_eye"):
            x, y = getattr(ca, key), getattr(cb, key)
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x, y)
    for r in a.base_to_world:
        np.testing.assert_array_equal(a.robot_base(r), b.robot_base(r))


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".json"])
def test_round_trip(tmp_path, suffix):
    calib = make_calibration()
    path = calib.save(tmp_path / f"calib{suffix}")
    assert_same(calib, Calibration.load(path))
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # atomic write leaves no temp file


@settings(max_examples=30)
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([1e-3, 1.0, 1e3]))
def test_round_trip_exact_for_random_transforms(tmp_path_factory, seed, scale):
    """Every float survives the text formats bit for bit, for poses near identity and with large translations."""
    rng = np.random.default_rng(seed)
    calib = make_calibration(rng)
    ext = random_transform(rng, scale)
    cams = dict(calib.cameras)
    cams["agentview"] = CameraCalibration(
        name="agentview", model="pinhole", image_size=SIZE, intrinsics=K_PIN, distortion=[], extrinsics=ext,
        timestamp=TS)
    calib = Calibration(cameras=cams, base_to_world=calib.base_to_world, timestamp=TS)
    d = tmp_path_factory.mktemp("rt")
    for suffix in (".yaml", ".json"):
        assert_same(calib, Calibration.load(calib.save(d / f"c{suffix}")))


def test_properties_and_lookup():
    calib = make_calibration()
    assert calib.camera("agentview").mount == "fixed" and calib.camera("wrist").mount == "wrist"
    assert calib.camera("agentview").needs_undistortion and not calib.camera("wrist").needs_undistortion
    assert calib.camera("agentview").obs_distortion is None
    np.testing.assert_array_equal(calib.camera("wrist").obs_distortion, D_FISH)
    np.testing.assert_array_equal(calib.robot_base("robot1"), np.eye(4))
    with pytest.raises(CalibrationError, match="no camera 'side'.*agentview"):
        calib.camera("side")
    model = calib.camera("wrist").camera_model()
    assert type(model).__name__ == "FisheyeCamera" and model.image_size == (480, 640)


def test_resolution_mismatch_fails_clearly(tmp_path):
    calib = Calibration.load(make_calibration().save(tmp_path / "c.yaml"))
    calib.camera("wrist", image_size=SIZE)  # the calibrated size is fine
    with pytest.raises(CalibrationError, match=r"'wrist' delivers 1280x720 images but its calibration is for 640x480"):
        calib.camera("wrist", image_size=(1280, 720))


def _base_dict():
    return make_calibration().to_dict()


def _mutate(path, value):
    def apply(d):
        node = d
        for key in path[:-1]:
            node = node[key]
        if value is KeyError:
            del node[path[-1]]
        else:
            node[path[-1]] = value
        return d
    return apply


R_BAD = [[1.0, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
REFLECT = [[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]


@pytest.mark.parametrize(
    "mutation, message",
    [
        (_mutate(["format"], "other"), "format: expected 'raven-calibration'"),
        (_mutate(["version"], 2), "version: this code reads version 1"),
        (_mutate(["timestamp"], KeyError), "timestamp: the key is missing"),
        (_mutate(["cameras"], {}), "cameras: expected a non-empty mapping"),
        (_mutate(["cameras", "agentview", "model"], "orthographic"), "cameras.agentview.model: expected 'pinhole' or"),
        (_mutate(["cameras", "agentview", "intrinsics"], KeyError),
         "cameras.agentview: the key 'intrinsics' is missing"),
        (_mutate(["cameras", "agentview", "focal"], 3.0), r"cameras.agentview: unknown keys \['focal'\]"),
        (_mutate(["cameras", "agentview", "image_size"], [640]), r"image_size: expected \[width, height\]"),
        (_mutate(["cameras", "agentview", "image_size"], [640.0, 480.0]), r"image_size: expected \[width, height\]"),
        (_mutate(["cameras", "agentview", "intrinsics"], [[1, 0], [0, 1]]), r"intrinsics: expected shape \(3, 3\)"),
        (_mutate(["cameras", "agentview", "intrinsics"], [[-5, 0, 300], [0, 5, 200], [0, 0, 1]]), "focal lengths must"),
        (_mutate(["cameras", "agentview", "intrinsics"], [[500, 0, 900], [0, 500, 200], [0, 0, 1]]),
         "principal point .* outside the 640x480 image"),
        (_mutate(["cameras", "agentview", "intrinsics"], [[500, 0, 300], [0, 500, float("nan")], [0, 0, 1]]),
         "must be finite"),
        (_mutate(["cameras", "agentview", "distortion"], [0.1, 0.2, 0.3]), "a pinhole camera takes"),
        (_mutate(["cameras", "wrist", "distortion"], [0.1, 0.2, 0.3, 0.4, 0.5]), "fisheye camera needs 4 coefficients"),
        (_mutate(["cameras", "wrist", "distortion"], [-0.5, 0.0, 0.0, 0.0]), "stops increasing"),
        (_mutate(["cameras", "agentview", "extrinsics"], R_BAD), "extrinsics: the rotation block is not orthonormal"),
        (_mutate(["cameras", "agentview", "extrinsics"], REFLECT), "negative determinant"),
        (_mutate(["cameras", "agentview", "extrinsics"], [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1]]),
         r"last row must be \[0, 0, 0, 1\]"),
        (_mutate(["cameras", "agentview", "hand_eye"], np.eye(4).tolist()), "exactly one of 'extrinsics'"),
        (_mutate(["cameras", "wrist", "hand_eye"], KeyError), "exactly one of 'extrinsics'"),
        (_mutate(["cameras", "wrist", "timestamp"], "yesterday"), "wrist.timestamp: expected an ISO 8601"),
        (_mutate(["cameras", "agentview", "reprojection_error_px"], -1.0), "reprojection_error_px: expected a number"),
        (_mutate(["robots", "robot0", "base_to_world"], R_BAD), "robots.robot0.base_to_world: the rotation block"),
    ],
)
def test_validation_errors_name_the_field(tmp_path, mutation, message):
    data = mutation(_base_dict())
    with pytest.raises(CalibrationError, match=message):
        Calibration.from_dict(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="bad.json"):  # loading names the file too
        Calibration.load(path)


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Calibration.load(tmp_path / "missing.yaml")
    (tmp_path / "c.txt").write_text("{}")
    with pytest.raises(CalibrationError, match="expected a .yaml, .yml or .json"):
        Calibration.load(tmp_path / "c.txt")
    (tmp_path / "c.yaml").write_text("cameras: [unclosed")
    with pytest.raises(CalibrationError, match="not valid YAML"):
        Calibration.load(tmp_path / "c.yaml")
    (tmp_path / "c.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="is not valid"):
        Calibration.load(tmp_path / "c.json")


def test_fisheye_monotonic_check():
    theta = check_fisheye_monotonic(K_FISH, D_FISH, SIZE)
    corner = np.hypot(639.5 - 319.2, -0.5 - 240.3) / 300.0  # normalised radius of the farthest corner
    t2 = theta**2
    assert theta * (1 + D_FISH[0] * t2 + D_FISH[1] * t2**2 + D_FISH[2] * t2**3 + D_FISH[3] * t2**4) == pytest.approx(
        corner, rel=1e-3)
    with pytest.raises(CalibrationError, match="stops increasing"):
        check_fisheye_monotonic(K_FISH, [-0.3, 0.0, 0.0, 0.0], SIZE)
    with pytest.raises(CalibrationError, match="beyond a 180 degree"):
        check_fisheye_monotonic(np.array([[50.0, 0, 319.5], [0, 50.0, 239.5], [0, 0, 1]]), [0.0] * 4, SIZE)


# ----------------------------------------------------------------------------------------------------------------
# intrinsics from synthetic checkerboard / ChArUco images
# ----------------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def board():
    return checkerboard_texture()


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
def test_checkerboard_intrinsics_recover_the_camera(board, model):
    tex, origin, ppm = board
    K, dist = (K_PIN, D_PIN) if model == "pinhole" else (K_FISH, D_FISH)
    distance, spread = ((0.3, 0.5), 0.35) if model == "pinhole" else ((0.2, 0.35), 0.7)
    rng = np.random.default_rng(0)
    poses = [look_at_board(rng, board_center(), distance, spread=spread) for _ in range(16)]
    images = [render(tex, origin, ppm, K, dist, model, p) for p in poses]
    res = calibrate_intrinsics(images, PATTERN, SQUARE, model=model)
    assert res.model == model and res.image_size == SIZE and len(res.used) >= 10
    assert res.rms_px < 0.2
    np.testing.assert_allclose(res.intrinsics, K, rtol=0, atol=1.5)  # ~0.3 % of the focal length
    detected = np.concatenate([detect_checkerboard(images[i], PATTERN) for i in res.used]).astype(np.float32)
    hull = cv2.convexHull(detected)
    assert cv2.contourArea(hull) > 0.45 * SIZE[0] * SIZE[1]
    # sub-pixel wherever the boards were seen
    assert projection_error(K, dist, res.intrinsics, res.distortion, model, region=hull) < 1.0
    # the board poses are recovered too
    for est, i in zip(res.board_to_camera, res.used):
        np.testing.assert_allclose(est[:3, 3], poses[i][:3, 3], atol=3e-3)
    # and the result becomes a valid calibration entry
    entry = res.to_camera_calibration("cam", extrinsics=np.eye(4))
    assert entry.reprojection_error_px == pytest.approx(res.rms_px)


def test_calibration_fails_clearly_without_boards(board):
    blank = [np.full((480, 640, 3), 128, np.uint8)] * 5
    with pytest.raises(CalibrationError, match="found in 0 of 5 images; at least 4"):
        calibrate_intrinsics(blank, PATTERN, SQUARE)
    assert detect_checkerboard(blank[0], PATTERN) is None
    with pytest.raises(ValueError, match="pattern_size: expected"):
        calibrate_intrinsics(blank, (8,), SQUARE)
    with pytest.raises(ValueError, match="model: expected one of"):
        calibrate_intrinsics(blank, PATTERN, SQUARE, model="orthographic")


@pytest.mark.skipif(not hasattr(cv2, "aruco") or not hasattr(cv2.aruco, "CharucoDetector"), reason="no cv2.aruco")
def test_charuco_intrinsics_recover_the_camera():
    board = make_charuco_board((7, 5), 0.04, 0.03)
    ppm, margin = 2500.0, 40
    tex = board.generateImage((int(7 * 0.04 * ppm) + 2 * margin, int(5 * 0.04 * ppm) + 2 * margin), marginSize=margin)
    rng = np.random.default_rng(1)
    center = np.array([0.14, 0.10, 0.0])
    poses = [look_at_board(rng, center, (0.35, 0.5), spread=0.35) for _ in range(12)]
    images = [render(tex, margin - 0.5, ppm, K_PIN, np.zeros(5), "pinhole", p) for p in poses]
    res = calibrate_intrinsics_charuco(images, board)
    assert len(res.used) >= 8 and res.rms_px < 0.5
    np.testing.assert_allclose(res.intrinsics, K_PIN, rtol=0, atol=3.0)
    detected = np.concatenate([detect_charuco(images[i], board)[1] for i in res.used]).astype(np.float32)
    hull = cv2.convexHull(detected)
    assert projection_error(K_PIN, np.zeros(5), res.intrinsics, res.distortion, "pinhole", region=hull) < 1.0


def test_undistorter_turns_a_distorted_image_into_the_pinhole_image(board):
    tex, origin, ppm = board
    pose = look_at_board(np.random.default_rng(3), board_center(), (0.35, 0.4))
    distorted = render(tex, origin, ppm, K_PIN, D_PIN, "pinhole", pose)
    ideal = render(tex, origin, ppm, K_PIN, np.zeros(5), "pinhole", pose)
    cal = CameraCalibration(name="c", model="pinhole", image_size=SIZE, intrinsics=K_PIN, distortion=D_PIN,
                            extrinsics=np.eye(4), timestamp=TS)
    out = Undistorter(cal)(distorted)
    inner = (slice(40, -40), slice(40, -40))
    before = np.abs(distorted.astype(float) - ideal)[inner].mean()
    after = np.abs(out.astype(float) - ideal)[inner].mean()
    assert after < 0.25 * before and after < 3.0
    with pytest.raises(CalibrationError, match="delivers 320x240"):
        Undistorter(cal)(np.zeros((240, 320, 3), np.uint8))


# ----------------------------------------------------------------------------------------------------------------
# extrinsics and hand-eye
# ----------------------------------------------------------------------------------------------------------------


def synthetic_hand_eye(rng, n, noise=0.0):
    """Known camera-to-TCP X and board-to-base Y; TCP poses G_i; board-to-camera = X^-1 G_i^-1 Y."""
    x = random_transform(rng, 0.05)
    y = random_transform(rng, 0.5)
    tcp, target = [], []
    for _ in range(n):
        g = random_transform(rng, 0.3)
        b2c = np.linalg.inv(x) @ np.linalg.inv(g) @ y
        if noise:
            b2c[:3, :3] = b2c[:3, :3] @ Rotation.from_rotvec(rng.normal(0, noise, 3)).as_matrix()
            b2c[:3, 3] += rng.normal(0, noise * 0.1, 3)
        tcp.append(g)
        target.append(b2c)
    return x, tcp, target


@pytest.mark.parametrize("method", ["tsai", "park", "horaud", "andreff", "daniilidis"])
def test_hand_eye_recovers_the_transform(method):
    x, tcp, target = synthetic_hand_eye(np.random.default_rng(5), 12)
    est = calibrate_hand_eye(tcp, target, method=method)
    np.testing.assert_allclose(est, x, atol=1e-6)


def test_hand_eye_with_noise_and_se3_inputs():
    x, tcp, target = synthetic_hand_eye(np.random.default_rng(6), 20, noise=2e-3)
    est = calibrate_hand_eye([SE3.from_matrix(torch.from_numpy(g)) for g in tcp], target)
    angle = np.linalg.norm(Rotation.from_matrix(est[:3, :3].T @ x[:3, :3]).as_rotvec())
    assert angle < 5e-3 and np.linalg.norm(est[:3, 3] - x[:3, 3]) < 5e-3
    with pytest.raises(ValueError, match=r"same number \(>= 3\) of captures"):
        calibrate_hand_eye(tcp[:2], target[:2])
    with pytest.raises(ValueError, match="method: expected one of"):
        calibrate_hand_eye(tcp, target, method="magic")
    with pytest.raises(CalibrationError, match=r"tcp_to_base\[0\]: the rotation block"):
        calibrate_hand_eye([np.array(R_BAD)] + tcp[1:], target)


def test_eye_to_hand_recovers_a_fixed_camera():
    rng = np.random.default_rng(7)
    cam_to_base = random_transform(rng, 1.0)
    board_to_tcp = random_transform(rng, 0.05)
    tcp, target = [], []
    for _ in range(12):
        g = random_transform(rng, 0.3)
        tcp.append(g)
        target.append(np.linalg.inv(cam_to_base) @ g @ board_to_tcp)
    np.testing.assert_allclose(calibrate_eye_to_hand(tcp, target), cam_to_base, atol=1e-6)


@settings(max_examples=50)
@given(g=gst.se3_elements(), seed=st.integers(0, 2**32 - 1))
def test_hand_eye_is_invariant_to_the_base_frame(g, seed):
    """Moving the robot base (every TCP pose left-multiplied by g) leaves camera-to-TCP unchanged."""
    _, tcp, target = synthetic_hand_eye(np.random.default_rng(seed), 10)

    def solve(tcp_poses: SE3, targets: torch.Tensor) -> torch.Tensor:
        mats = tcp_poses.as_matrix().detach().double().numpy()
        return torch.from_numpy(calibrate_hand_eye(list(mats), list(targets.numpy())))

    poses = SE3.from_matrix(torch.from_numpy(np.stack(tcp)))
    assert_invariant(solve, (poses, torch.from_numpy(np.stack(target))), ("poses", None), g=g, atol=1e-7, rtol=1e-7)


@given(g=gst.se3_elements(), b2c=gst.se3_elements(max_translation=1.0), b2w=gst.se3_elements())
def test_fixed_camera_extrinsics_are_equivariant(g, b2c, b2w):
    """Moving the world (board-to-world left-multiplied by g) moves the camera with it: c2w -> g c2w."""

    def solve(board_to_camera: SE3, board_to_world: SE3) -> SE3:
        m = fixed_camera_extrinsics(board_to_camera.as_matrix().numpy(), board_to_world.as_matrix().numpy())
        return SE3.from_matrix(torch.from_numpy(m), validate=False)

    assert_equivariant(solve, (b2c, b2w), (None, "poses"), "poses", g=g)


def test_fixed_camera_extrinsics_compose():
    rng = np.random.default_rng(8)
    b2c, b2w = random_transform(rng), random_transform(rng)
    c2w = fixed_camera_extrinsics(b2c, b2w)
    p_board = rng.normal(size=3)
    p_cam = b2c[:3, :3] @ p_board + b2c[:3, 3]
    np.testing.assert_allclose(c2w[:3, :3] @ p_cam + c2w[:3, 3], b2w[:3, :3] @ p_board + b2w[:3, 3], atol=1e-12)


def test_wrist_hand_eye_from_rendered_images(board):
    """End to end: images of a fixed board from a fisheye wrist camera -> board poses -> hand-eye transform."""
    tex, origin, ppm = board
    rng = np.random.default_rng(9)
    x = np.eye(4)  # camera-to-TCP: a camera 4 cm in front of the flange, slightly rotated
    x[:3, :3] = Rotation.from_rotvec([0.05, -0.08, 0.3]).as_matrix()
    x[:3, 3] = [0.01, -0.03, 0.04]
    board_to_base = np.eye(4)
    board_to_base[:3, 3] = [0.5, 0.0, 0.0]
    obj = checkerboard_points(PATTERN, SQUARE)
    tcp, target = [], []
    for _ in range(8):
        b2c = look_at_board(rng, board_center(), (0.2, 0.3))
        # the TCP pose that puts the camera there: board_to_base = tcp @ x @ b2c
        g = board_to_base @ np.linalg.inv(b2c) @ np.linalg.inv(x)
        image = render(tex, origin, ppm, K_FISH, D_FISH, "fisheye", b2c, ss=1)
        corners = detect_checkerboard(image, PATTERN)
        assert corners is not None
        est = board_pose(obj, corners, K_FISH, D_FISH, model="fisheye")
        np.testing.assert_allclose(est[:3, 3], b2c[:3, 3], atol=3e-3)
        tcp.append(g)
        target.append(est)
    est_x = calibrate_hand_eye(tcp, target)
    assert np.linalg.norm(est_x[:3, 3] - x[:3, 3]) < 5e-3
    assert np.linalg.norm(Rotation.from_matrix(est_x[:3, :3].T @ x[:3, :3]).as_rotvec()) < 1e-2
