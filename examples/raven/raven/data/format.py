"""The RAVEN episode format: in-memory dataclasses, constants and validation.

One episode of ``T`` steps holds, for every camera, the RGB frames together with that
step's intrinsics and camera-to-world extrinsics (wrist cameras move), the camera model and
its distortion; for every robot arm the end-effector pose (quaternion order in the field
name) and the gripper state; and for every arm the commanded absolute end-effector target.

Conventions (see ``DESIGN.md`` and :doc:`/conventions`):

- images: ``uint8[T, H, W, 3]`` RGB, row 0 = top of the image (OpenCV orientation);
- pixels: ``u`` = column, ``v`` = row, **pixel centres at integer coordinates**;
- extrinsics: camera-to-world ``[4, 4]``, OpenCV camera frame (x right, y down, z forward);
- quaternions: scalar first, ``*_quat_wxyz``; unit norm is validated;
- gripper actions: ``-1`` open, ``+1`` closed (robosuite).

Every array is validated when a stream is built (shape, dtype, finite values, unit
quaternions, rotation matrices, intrinsics of the form ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``),
so a file that was written is a file that loads.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "IMAGE_CONVENTION",
    "PIXEL_CENTER",
    "QUAT_NORM_TOL",
    "ROTATION_TOL",
    "CameraStream",
    "RobotStream",
    "ActionStream",
    "Episode",
    "EpisodeBuilder",
    "check_step",
    "known_camera_models",
    "stack_steps",
    "validate_metadata",
]

#: value of ``meta.json["format"]`` and of the ``format`` attribute of every episode file
FORMAT_NAME = "raven-episodes"
#: bumped on incompatible layout changes; readers refuse newer versions
FORMAT_VERSION = 1
#: image orientation: row 0 is the top of the image
IMAGE_CONVENTION = "opencv"
#: pixel (row i, column j) is the point (u, v) = (j, i)
PIXEL_CENTER = "integer"
#: allowed deviation of a quaternion's norm from 1
QUAT_NORM_TOL = 1e-3
#: allowed deviation of ``R^T R`` from the identity and of ``det R`` from 1
ROTATION_TOL = 1e-4


# --------------------------------------------------------------------------------------
# array checks (numpy; the data module must import without torch-side geotok helpers)
# --------------------------------------------------------------------------------------


def _as_float_array(name: str, value: Any) -> np.ndarray:
    if value is None:
        raise ValueError(f"{name}: expected an array, got None")
    try:
        arr = np.asarray(value)
    except Exception as exc:  # pragma: no cover - exotic inputs
        raise TypeError(f"{name}: expected an array-like of numbers, got {type(value).__name__}") from exc
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise TypeError(f"{name}: expected a numeric array, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    return arr


def _check_shape(name: str, arr: np.ndarray, shape: Sequence[int | None]) -> None:
    """``None`` in ``shape`` matches any size."""
    ok = arr.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, arr.shape))
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(arr.shape)}")


def _check_finite(name: str, arr: np.ndarray) -> None:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name}: expected finite values, found {arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}")


def _check_unit_quat(name: str, q: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(q, axis=-1)
    dev = np.abs(norm - 1.0)
    if dev.size and dev.max() > QUAT_NORM_TOL:
        i = int(np.argmax(dev))
        raise ValueError(
            f"{name}: expected unit quaternions (w, x, y, z), step {i} has norm {norm.reshape(-1)[i]:.6g}"
        )
    return q / norm[..., None]


def _check_rigid(name: str, T: np.ndarray) -> None:
    bottom = T[..., 3, :]
    if not np.allclose(bottom, [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f"{name}: expected the last row of every 4x4 transform to be [0, 0, 0, 1]")
    R = T[..., :3, :3]
    err = np.abs(np.einsum("...ji,...jk->...ik", R, R) - np.eye(3)).max(axis=(-2, -1))
    det = np.linalg.det(R)
    bad = (err > ROTATION_TOL) | (np.abs(det - 1.0) > ROTATION_TOL)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"{name}: expected rotation matrices (orthonormal, det +1) in [:3, :3], "
            f"step {i} has max|R^T R - I| = {err[i]:.3g}, det = {det[i]:.6g}"
        )


def _check_intrinsics(name: str, K: np.ndarray) -> None:
    if not np.allclose(K[..., 2, :], [0.0, 0.0, 1.0], atol=1e-9) or not np.allclose(K[..., 1, 0], 0.0, atol=1e-9):
        raise ValueError(f"{name}: expected intrinsics of the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    if np.any(K[..., 0, 0] <= 0) or np.any(K[..., 1, 1] <= 0):
        raise ValueError(f"{name}: expected positive focal lengths fx = K[0, 0] and fy = K[1, 1]")


def validate_metadata(name: str, metadata: Mapping[str, Any] | None) -> dict[str, Any]:
    """Check that ``metadata`` is a JSON object (string keys, serializable values) and return a copy.

    The copy went through a JSON round trip, so what is stored is what is read back
    (tuples become lists, numpy scalars become Python numbers).
    """
    if metadata is None:
        return {}
    if not isinstance(metadata, Mapping):
        raise TypeError(f"{name}: expected a mapping with string keys, got {type(metadata).__name__}")
    for key in metadata:
        if not isinstance(key, str):
            raise TypeError(f"{name}: expected string keys, got key {key!r}")
    try:
        text = json.dumps(dict(metadata), default=_json_default, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected JSON-serializable values (finite numbers): {exc}") from exc
    return json.loads(text)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serializable")


# --------------------------------------------------------------------------------------
# streams
# --------------------------------------------------------------------------------------


def known_camera_models() -> Mapping[str, type]:
    """geotok's camera-model registry, :data:`geotok.cameras.CAMERA_MODELS` (name -> camera class): the camera
    models a dataset may name, the ones the RAVEN encoder builds.

    Imported on first use, so that writing datasets does not import torch before it is needed.
    """
    from geotok.cameras import CAMERA_MODELS

    return CAMERA_MODELS


@dataclass
class CameraStream:
    """One camera over an episode.

    Attributes:
        rgb: ``uint8[T, H, W, 3]`` frames, row 0 at the top (OpenCV orientation).
        intrinsics: ``float64[T, 3, 3]`` per-step ``K`` (integer pixel centres).
        extrinsics: ``float64[T, 4, 4]`` per-step camera-to-world transform, OpenCV camera frame.
        model: a name in geotok's camera-model registry, :data:`geotok.cameras.CAMERA_MODELS`.
        distortion: ``float64[T, 4]`` Kannala-Brandt ``k1..k4`` for ``"fisheye"``; zeros for
            ``"pinhole"`` and ``"equidistant"`` (``None`` means zeros).

    A single ``[3, 3]`` / ``[4, 4]`` / ``[4]`` array is broadcast to every step (a fixed camera).
    """

    rgb: np.ndarray
    intrinsics: np.ndarray
    extrinsics: np.ndarray
    model: str = "pinhole"
    distortion: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.validate("camera")

    @property
    def num_steps(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)`` of the frames."""
        return int(self.rgb.shape[1]), int(self.rgb.shape[2])

    def validate(self, name: str = "camera") -> None:
        """Check and normalise every field in place; raises ``ValueError`` naming the field."""
        models = known_camera_models()
        if not isinstance(self.model, str) or self.model not in models:
            raise ValueError(f"{name}.model: expected one of {sorted(models)}, got {self.model!r}")
        rgb = np.asarray(self.rgb)
        if rgb.dtype != np.uint8:
            raise TypeError(f"{name}.rgb: expected dtype uint8 (RGB 0..255), got {rgb.dtype}")
        _check_shape(f"{name}.rgb", rgb, (None, None, None, 3))
        T, H, W = rgb.shape[:3]
        if T < 1 or H < 1 or W < 1:
            raise ValueError(f"{name}.rgb: expected T, H, W >= 1, got shape {tuple(rgb.shape)}")
        self.rgb = np.ascontiguousarray(rgb)

        K = _as_float_array(f"{name}.intrinsics", self.intrinsics)
        if K.shape == (3, 3):
            K = np.broadcast_to(K, (T, 3, 3))
        _check_shape(f"{name}.intrinsics", K, (T, 3, 3))
        _check_finite(f"{name}.intrinsics", K)
        _check_intrinsics(f"{name}.intrinsics", K)
        self.intrinsics = np.ascontiguousarray(K)

        E = _as_float_array(f"{name}.extrinsics", self.extrinsics)
        if E.shape == (4, 4):
            E = np.broadcast_to(E, (T, 4, 4))
        _check_shape(f"{name}.extrinsics", E, (T, 4, 4))
        _check_finite(f"{name}.extrinsics", E)
        _check_rigid(f"{name}.extrinsics", E)
        self.extrinsics = np.ascontiguousarray(E)

        if self.distortion is None:
            if self.model == "fisheye":
                raise ValueError(f"{name}.distortion: the 'fisheye' model needs k1..k4, got None")
            D = np.zeros((T, 4))
        else:
            D = _as_float_array(f"{name}.distortion", self.distortion)
            if D.shape == (4,):
                D = np.broadcast_to(D, (T, 4))
            _check_shape(f"{name}.distortion", D, (T, 4))
            _check_finite(f"{name}.distortion", D)
            if self.model != "fisheye" and np.any(D != 0):
                raise ValueError(
                    f"{name}.distortion: the {self.model!r} model has no distortion coefficients: expected "
                    "zeros (undistort the images first, or use model='fisheye' with Kannala-Brandt k1..k4)"
                )
        self.distortion = np.ascontiguousarray(D)


def _check_pose_stream(pos_name: str, pos: Any, quat_name: str, quat: Any) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(T >= 1, 3)`` and unit wxyz quaternions ``(T, 4)``, finite; quaternions normalised."""
    p = _as_float_array(pos_name, pos)
    _check_shape(pos_name, p, (None, 3))
    if p.shape[0] < 1:
        raise ValueError(f"{pos_name}: expected at least one step, got shape {p.shape}")
    _check_finite(pos_name, p)
    q = _as_float_array(quat_name, quat)
    _check_shape(quat_name, q, (p.shape[0], 4))
    _check_finite(quat_name, q)
    return p, _check_unit_quat(quat_name, q)


@dataclass
class RobotStream:
    """The measured state of one arm over an episode (world frame).

    Attributes:
        eef_pos: ``float64[T, 3]`` end-effector position.
        eef_quat_wxyz: ``float64[T, 4]`` end-effector orientation, scalar first (normalised on validation).
        gripper: ``float64[T, G]`` gripper state (for example finger joint positions), ``G >= 1``.
    """

    eef_pos: np.ndarray
    eef_quat_wxyz: np.ndarray
    gripper: np.ndarray

    def __post_init__(self) -> None:
        self.validate("robot")

    @property
    def num_steps(self) -> int:
        return int(self.eef_pos.shape[0])

    def validate(self, name: str = "robot") -> None:
        """Check and normalise every field in place; raises ``ValueError`` naming the field."""
        p, q = _check_pose_stream(f"{name}.eef_pos", self.eef_pos, f"{name}.eef_quat_wxyz", self.eef_quat_wxyz)
        T = p.shape[0]
        g = _as_float_array(f"{name}.gripper", self.gripper)
        if g.ndim == 1:
            g = g[:, None]
        _check_shape(f"{name}.gripper", g, (T, None))
        if g.shape[1] < 1:
            raise ValueError(f"{name}.gripper: expected G >= 1 gripper values per step, got shape {g.shape}")
        _check_finite(f"{name}.gripper", g)
        self.eef_pos, self.eef_quat_wxyz, self.gripper = (np.ascontiguousarray(a) for a in (p, q, g))


@dataclass
class ActionStream:
    """The commanded absolute end-effector targets of one arm (world frame).

    Attributes:
        target_pos: ``float64[T, 3]`` target position.
        target_quat_wxyz: ``float64[T, 4]`` target orientation, scalar first (normalised on validation).
        gripper: ``float64[T, 1]`` gripper command, ``-1`` open, ``+1`` closed.
    """

    target_pos: np.ndarray
    target_quat_wxyz: np.ndarray
    gripper: np.ndarray

    def __post_init__(self) -> None:
        self.validate("action")

    @property
    def num_steps(self) -> int:
        return int(self.target_pos.shape[0])

    def validate(self, name: str = "action") -> None:
        """Check and normalise every field in place; raises ``ValueError`` naming the field."""
        p, q = _check_pose_stream(f"{name}.target_pos", self.target_pos, f"{name}.target_quat_wxyz", self.target_quat_wxyz)
        T = p.shape[0]
        g = _as_float_array(f"{name}.gripper", self.gripper)
        if g.ndim == 1:
            g = g[:, None]
        _check_shape(f"{name}.gripper", g, (T, 1))
        _check_finite(f"{name}.gripper", g)
        self.target_pos, self.target_quat_wxyz, self.gripper = (np.ascontiguousarray(a) for a in (p, q, g))


# --------------------------------------------------------------------------------------
# episode
# --------------------------------------------------------------------------------------


def _check_name(kind: str, key: Any) -> None:
    if not isinstance(key, str) or not key or "/" in key or key.startswith("."):
        raise ValueError(f"{kind}: expected a non-empty name without '/' or a leading '.', got {key!r}")


@dataclass
class Episode:
    """One demonstration: cameras, robot states and actions over ``T`` steps plus JSON metadata.

    Attributes:
        cameras: camera name -> :class:`CameraStream` (at least one camera).
        robots: arm name (``"robot0"``, ...) -> :class:`RobotStream` (at least one arm).
        actions: arm name -> :class:`ActionStream`; the same names as ``robots``.
        metadata: JSON object (task, seed, success, env_args, ...).
    """

    cameras: dict[str, CameraStream]
    robots: dict[str, RobotStream]
    actions: dict[str, ActionStream]
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_steps(self) -> int:
        return next(iter(self.robots.values())).num_steps

    @property
    def camera_models(self) -> dict[str, str]:
        return {name: cam.model for name, cam in self.cameras.items()}

    def validate(self) -> None:
        """Check names, stream types and that every stream has the same number of steps."""
        for attr, cls in (("cameras", CameraStream), ("robots", RobotStream), ("actions", ActionStream)):
            streams = getattr(self, attr)
            if not isinstance(streams, Mapping):
                raise TypeError(f"episode.{attr}: expected a dict name -> {cls.__name__}, got {type(streams).__name__}")
            if not streams:
                raise ValueError(f"episode.{attr}: expected at least one entry, got none")
            for key, value in streams.items():
                _check_name(f"episode.{attr} name", key)
                if not isinstance(value, cls):
                    raise TypeError(f"episode.{attr}[{key!r}]: expected a {cls.__name__}, got {type(value).__name__}")
            setattr(self, attr, dict(streams))
        if set(self.actions) != set(self.robots):
            raise ValueError(
                f"episode.actions: expected one action stream per robot {sorted(self.robots)}, got {sorted(self.actions)}"
            )
        lengths = {f"cameras[{k!r}]": v.num_steps for k, v in self.cameras.items()}
        lengths.update({f"robots[{k!r}]": v.num_steps for k, v in self.robots.items()})
        lengths.update({f"actions[{k!r}]": v.num_steps for k, v in self.actions.items()})
        if len(set(lengths.values())) != 1:
            raise ValueError(f"episode: expected every stream to have the same number of steps T, got {lengths}")
        self.metadata = validate_metadata("episode.metadata", self.metadata)

    def observation(self, t: int) -> dict[str, Any]:
        """The single-step observation dict of the RAVEN data contract at step ``t``."""
        T = self.num_steps
        if not -T <= t < T:
            raise IndexError(f"t: expected -{T} <= t < {T}, got {t}")
        return {
            "cameras": {
                n: {
                    "rgb": c.rgb[t],
                    "intrinsics": c.intrinsics[t].copy(),
                    "extrinsics": c.extrinsics[t].copy(),
                    "model": c.model,
                    "distortion": None if c.model != "fisheye" else c.distortion[t].copy(),
                }
                for n, c in self.cameras.items()
            },
            "robots": {
                n: {"eef_pos": r.eef_pos[t].copy(), "eef_quat_wxyz": r.eef_quat_wxyz[t].copy(), "gripper": r.gripper[t].copy()}
                for n, r in self.robots.items()
            },
        }

    def action(self, t: int) -> dict[str, dict[str, np.ndarray]]:
        """The single-step action dict of the RAVEN data contract at step ``t``."""
        return {
            n: {"target_pos": a.target_pos[t].copy(), "target_quat_wxyz": a.target_quat_wxyz[t].copy(), "gripper": a.gripper[t].copy()}
            for n, a in self.actions.items()
        }

    @classmethod
    def from_steps(
        cls,
        observations: Sequence[Mapping[str, Any]],
        actions: Sequence[Mapping[str, Any]],
        metadata: Mapping[str, Any] | None = None,
    ) -> "Episode":
        """Stack per-step observation and action dicts (the RAVEN data contract) into an episode.

        Args:
            observations: ``T`` observation dicts ``{"cameras": ..., "robots": ...}``.
            actions: ``T`` action dicts ``{arm: {"target_pos", "target_quat_wxyz", "gripper"}}``;
                action ``t`` is the command issued after observing step ``t``.
            metadata: JSON object stored with the episode.
        """
        builder = EpisodeBuilder()
        if len(observations) != len(actions):
            raise ValueError(
                f"actions: expected one action per observation ({len(observations)}), got {len(actions)}"
            )
        for obs, act in zip(observations, actions):
            builder.add_step(obs, act)
        return builder.build(metadata)


class EpisodeBuilder:
    """Collects per-step observation/action dicts in memory and builds an :class:`Episode`.

    For streaming straight to disk (long real-robot recordings) use
    :meth:`raven.data.DatasetWriter.record_episode` instead, which has the same ``add_step``.
    """

    def __init__(self) -> None:
        self._obs: list[Mapping[str, Any]] = []
        self._act: list[Mapping[str, Any]] = []

    def __len__(self) -> int:
        return len(self._obs)

    def add_step(self, obs: Mapping[str, Any], action: Mapping[str, Any]) -> None:
        """Append one step (checked for the same cameras/robots as the first step)."""
        check_step(obs, action, reference=(self._obs[0], self._act[0]) if self._obs else None)
        self._obs.append(obs)
        self._act.append(action)

    def build(self, metadata: Mapping[str, Any] | None = None) -> Episode:
        if not self._obs:
            raise ValueError("episode: expected at least one step, got none")
        return Episode(**stack_steps(self._obs, self._act), metadata=dict(metadata or {}))


def check_step(
    obs: Mapping[str, Any],
    action: Mapping[str, Any],
    reference: tuple[Mapping[str, Any], Mapping[str, Any]] | None = None,
) -> None:
    """Check the structure of one step; with ``reference``, that it has the same cameras, models and robots."""
    if not isinstance(obs, Mapping) or "cameras" not in obs or "robots" not in obs:
        raise ValueError("obs: expected a dict with keys 'cameras' and 'robots'")
    if not isinstance(action, Mapping):
        raise TypeError(f"action: expected a dict arm -> targets, got {type(action).__name__}")
    for name, cam in obs["cameras"].items():
        for key in ("rgb", "intrinsics", "extrinsics"):
            if key not in cam or cam[key] is None:
                raise ValueError(f"obs['cameras'][{name!r}]: missing {key!r} (camera parameters are required)")
    for name, rob in obs["robots"].items():
        for key in ("eef_pos", "eef_quat_wxyz", "gripper"):
            if key not in rob:
                raise ValueError(f"obs['robots'][{name!r}]: missing {key!r}")
    for name, act in action.items():
        for key in ("target_pos", "target_quat_wxyz", "gripper"):
            if key not in act:
                raise ValueError(f"action[{name!r}]: missing {key!r}")
    if reference is not None:
        ref_obs, ref_act = reference
        if set(obs["cameras"]) != set(ref_obs["cameras"]):
            raise ValueError(f"obs['cameras']: expected cameras {sorted(ref_obs['cameras'])}, got {sorted(obs['cameras'])}")
        for name, cam in obs["cameras"].items():
            if cam.get("model", "pinhole") != ref_obs["cameras"][name].get("model", "pinhole"):
                raise ValueError(f"obs['cameras'][{name!r}]['model']: changed within the episode")
        if set(obs["robots"]) != set(ref_obs["robots"]):
            raise ValueError(f"obs['robots']: expected robots {sorted(ref_obs['robots'])}, got {sorted(obs['robots'])}")
        if set(action) != set(ref_act):
            raise ValueError(f"action: expected arms {sorted(ref_act)}, got {sorted(action)}")


def stack_steps(
    observations: Sequence[Mapping[str, Any]], actions: Sequence[Mapping[str, Any]]
) -> dict[str, dict[str, Any]]:
    """Stack per-step dicts into keyword arguments for :class:`Episode` (streams, unvalidated metadata-free)."""
    first = observations[0]
    cameras = {}
    for name, cam0 in first["cameras"].items():
        model = cam0.get("model", "pinhole")
        dist = [o["cameras"][name].get("distortion") for o in observations]
        cameras[name] = CameraStream(
            rgb=np.stack([np.asarray(o["cameras"][name]["rgb"]) for o in observations]),
            intrinsics=np.stack([np.asarray(o["cameras"][name]["intrinsics"], dtype=np.float64) for o in observations]),
            extrinsics=np.stack([np.asarray(o["cameras"][name]["extrinsics"], dtype=np.float64) for o in observations]),
            model=model,
            distortion=None if all(d is None for d in dist) else np.stack([np.zeros(4) if d is None else np.asarray(d, dtype=np.float64) for d in dist]),
        )
    robots = {
        name: RobotStream(
            eef_pos=np.stack([np.asarray(o["robots"][name]["eef_pos"], dtype=np.float64) for o in observations]),
            eef_quat_wxyz=np.stack([np.asarray(o["robots"][name]["eef_quat_wxyz"], dtype=np.float64) for o in observations]),
            gripper=np.stack([np.atleast_1d(np.asarray(o["robots"][name]["gripper"], dtype=np.float64)) for o in observations]),
        )
        for name in first["robots"]
    }
    acts = {
        name: ActionStream(
            target_pos=np.stack([np.asarray(a[name]["target_pos"], dtype=np.float64) for a in actions]),
            target_quat_wxyz=np.stack([np.asarray(a[name]["target_quat_wxyz"], dtype=np.float64) for a in actions]),
            gripper=np.stack([np.atleast_1d(np.asarray(a[name]["gripper"], dtype=np.float64)) for a in actions]),
        )
        for name in actions[0]
    }
    return {"cameras": cameras, "robots": robots, "actions": acts}
