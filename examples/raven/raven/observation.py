"""Typed observations: built and validated once where data enters, trusted inside the model.

An observation-history batch arrives as the nested dict of the "Training samples" contract
(``obs["cameras"][name]["rgb" | "intrinsics" | "extrinsics" | "distortion"]``,
``obs["robots"][arm]["eef_pos" | "eef_quat_wxyz" | "gripper"]``, leading dimensions ``(B, To)``).
:class:`ObservationProcessor` turns it into an :class:`Observation`:

* one :class:`CameraView` per camera: the image ``uint8 (*B, 3, h, w)``, a geotok
  :class:`~geotok.cameras.CameraModel` of batch shape ``B`` (built from the intrinsics, the
  distortion and the image size, its parameters checked) and the camera-to-world extrinsics as a
  validated :class:`~geotok.groups.SE3` (rotation re-orthonormalized: float32 storage);
* one :class:`ArmState` per arm: the end-effector pose as a validated ``SE3`` (the stored
  quaternion renormalized first, in one place: :func:`unit_quat_wxyz`) and the gripper
  state ``(*B, G)``.

Every check reads tensor values, so the processor runs once per batch where the data enters (on
the host, before the batch goes to the device, when the caller can): :class:`raven.policy.RavenPolicy`
for one observation history at a time (deployment and evaluation go through it), and
:meth:`raven.model.RavenModel.prepare_observation` for a training batch. The model's forward
pass takes the typed values and validates nothing again, so it performs no host-device
synchronisation (``tests/raven/test_observation.py`` counts them with
:func:`geotok.testing.count_host_syncs`).

The geometry is cast to the model's dtype *before* it is checked and built, as the encoder did
before this module existed, so the numbers are the same to the last bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import torch
from torch import Tensor

from geotok.cameras import CameraModel, camera_from_parameters
import geotok.groups as groups
from geotok.groups import SE3

__all__ = ["CameraView", "ArmState", "Observation", "ObservationProcessor", "pose_from_pos_quat_wxyz", "unit_quat_wxyz"]


def unit_quat_wxyz(quat_wxyz: Tensor) -> Tensor:
    """Stored quaternions ``(..., 4)`` renormalized to unit norm (float32 storage leaves them a few ulp off).

    The one place RAVEN renormalizes a quaternion (observations, targets, normalizer statistics); a zero
    quaternion becomes NaN, which the unit check that follows refuses.
    """
    return quat_wxyz / quat_wxyz.norm(dim=-1, keepdim=True)


def pose_from_pos_quat_wxyz(position: Tensor, quat_wxyz: Tensor) -> SE3:
    """A validated ``SE3 (...)`` from positions ``(..., 3)`` and stored quaternions ``(..., 4)`` (w first),
    renormalized first (:func:`unit_quat_wxyz`)."""
    return SE3.from_pos_quat_wxyz(position, unit_quat_wxyz(quat_wxyz))


def _differs(x: Tensor, device: Any, dtype: torch.dtype | None) -> bool:
    """Whether ``x.to(device, dtype)`` would change ``x`` (``None``: keep)."""
    return (dtype is not None and x.dtype != dtype) or (device is not None and x.device != torch.device(device))


@dataclass(frozen=True)
class CameraView:
    """One camera's view, batch shape ``B`` (``(B, To)`` in a model batch).

    Attributes:
        image: ``uint8 (*B, 3, h, w)``, row 0 at the top (OpenCV orientation).
        camera: the camera model of that image (crop-adjusted intrinsics), batch shape ``B``.
        extrinsics: camera-to-world poses, OpenCV camera frame, ``SE3 (*B)``.
    """

    image: Tensor
    camera: CameraModel
    extrinsics: SE3

    def to(self, device: Any = None, dtype: torch.dtype | None = None) -> CameraView:
        """The view on ``device`` with its geometry in ``dtype`` (the image stays ``uint8``); not re-validated."""
        ext, camera, image = self.extrinsics, self.camera, self.image
        if _differs(ext.rotation, device, dtype):
            ext = SE3.unchecked(ext.rotation.to(device=device, dtype=dtype), ext.translation.to(device=device, dtype=dtype))
        if _differs(camera.intrinsics, device, dtype):
            camera = camera.to(device=device, dtype=dtype)
        if _differs(image, device, None):
            image = image.to(device)
        return CameraView(image, camera, ext)


@dataclass(frozen=True)
class ArmState:
    """One arm's state, batch shape ``B``.

    Attributes:
        pose: end-effector pose (frame-to-world), ``SE3 (*B)``.
        gripper: gripper state ``(*B, G)`` (not normalized).
    """

    pose: SE3
    gripper: Tensor

    def to(self, device: Any = None, dtype: torch.dtype | None = None) -> ArmState:
        """The state on ``device`` in ``dtype``; not re-validated."""
        pose, gripper = self.pose, self.gripper
        if _differs(pose.rotation, device, dtype):
            pose = SE3.unchecked(pose.rotation.to(device=device, dtype=dtype), pose.translation.to(device=device, dtype=dtype))
        if _differs(gripper, device, dtype):
            gripper = gripper.to(device=device, dtype=dtype)
        return ArmState(pose, gripper)


@dataclass(frozen=True)
class Observation:
    """A validated observation (history) batch: the cameras and arms by name, in the model's order.

    Attributes:
        cameras: :class:`CameraView` per camera name.
        arms: :class:`ArmState` per arm name.
    """

    cameras: dict[str, CameraView]
    arms: dict[str, ArmState]

    @property
    def batch_shape(self) -> torch.Size:
        """The leading dimensions shared by every field (``(B, To)`` in a model batch)."""
        return next(iter(self.arms.values())).pose.shape

    def eef_poses(self, names: Sequence[str] | None = None) -> SE3:
        """The end-effector poses stacked over the arms: ``SE3 (*B, A)``, arms in ``names`` order (default: all)."""
        names = list(self.arms) if names is None else names
        return SE3.stack([self.arms[n].pose for n in names], dim=-1)

    def to(self, device: Any = None, dtype: torch.dtype | None = None) -> Observation:
        """The observation on ``device`` with its geometry and gripper states in ``dtype``; not re-validated."""
        return Observation({c: v.to(device, dtype) for c, v in self.cameras.items()},
                           {a: s.to(device, dtype) for a, s in self.arms.items()})


def _tensor(value: Any, name: str, trailing: tuple[int | None, ...], batch: torch.Size | None) -> Tensor:
    """``value`` if it is a tensor of shape ``(*batch, *trailing)`` (``None``: any size)."""
    if not isinstance(value, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(value).__name__}")
    n = len(trailing)
    have = tuple(value.shape[value.ndim - n:]) if value.ndim >= n else ()
    if value.ndim < n or any(t is not None and h != t for h, t in zip(have, trailing)) or (
        batch is not None and value.shape[: value.ndim - n] != batch
    ):
        lead = "*B" if batch is None else ", ".join(str(s) for s in batch)
        want = ", ".join([lead] + ["*" if s is None else str(s) for s in trailing])
        raise ValueError(f"{name}: expected shape ({want}), got {tuple(value.shape)}")
    return value


class ObservationProcessor:
    """Builds and validates :class:`Observation` s from the "Training samples" dicts (the one place that does).

    Args:
        cameras: camera names, in the model's order (more cameras in the dict are ignored).
        camera_models: model name per camera (``"pinhole"``, ``"fisheye"``, ``"equidistant"``).
        robots: arm names, in the model's order.
        gripper_dims: gripper state size per arm (``None``: any).
        n_obs_steps: the history length ``To``: the images must be ``(B, To, 3, h, w)``
            (``None``: any leading dimensions).

    Call it as ``processor(obs, dtype=..., device=...)``; an :class:`Observation` passes through
    (cast and moved, not checked again).
    """

    def __init__(
        self,
        cameras: Sequence[str],
        camera_models: Sequence[str],
        robots: Sequence[str],
        gripper_dims: Sequence[int] | None = None,
        n_obs_steps: int | None = None,
    ) -> None:
        if len(camera_models) != len(cameras):
            raise ValueError(f"camera_models: expected one model per camera ({len(cameras)}), got {len(camera_models)}")
        if gripper_dims is not None and len(gripper_dims) != len(robots):
            raise ValueError(f"gripper_dims: expected one gripper size per arm ({len(robots)}), got {len(gripper_dims)}")
        self.cameras, self.camera_models, self.robots = list(cameras), list(camera_models), list(robots)
        self.gripper_dims = None if gripper_dims is None else [int(g) for g in gripper_dims]
        self.n_obs_steps = None if n_obs_steps is None else int(n_obs_steps)

    def __call__(
        self, obs: Mapping[str, Any] | Observation, *, dtype: torch.dtype | None = None, device: Any = None
    ) -> Observation:
        """Validate ``obs`` and build its typed form.

        Args:
            obs: the observation dict (tensors with leading dimensions ``B``), or an :class:`Observation`.
            dtype: floating dtype of the geometry and gripper states (default: as given).
            device: where the result lives (default: where ``obs`` is); checked where it was given.

        Raises:
            ValueError: a missing camera or arm, a wrong shape, non-finite values, intrinsics that are
                not a camera's, extrinsics that are not rigid, a quaternion of zero norm.
            TypeError: a field that is not a tensor, an image that is not ``uint8``.
        """
        if isinstance(obs, Observation):
            return obs.to(device, dtype)
        if not isinstance(obs, Mapping) or "cameras" not in obs or "robots" not in obs:
            raise ValueError(f"obs: expected a dict with 'cameras' and 'robots' (the RAVEN data contract), got "
                             f"{sorted(obs) if isinstance(obs, Mapping) else type(obs).__name__}")
        cams, robots = obs["cameras"], obs["robots"]
        missing = [c for c in self.cameras if c not in cams]
        if missing:
            raise ValueError(f"obs: cameras {missing} missing (has {sorted(cams)})")
        missing = [r for r in self.robots if r not in robots]
        if missing:
            raise ValueError(f"obs: robots {missing} missing (has {sorted(robots)})")
        first = _tensor(cams[self.cameras[0]].get("rgb"), f"obs['cameras'][{self.cameras[0]!r}]['rgb']", (), None)
        if self.n_obs_steps is not None and (first.ndim != 5 or first.shape[1] != self.n_obs_steps):
            raise ValueError(f"obs: rgb expected (B, {self.n_obs_steps}, 3, h, w), got {tuple(first.shape)}")
        if first.ndim < 3:
            raise ValueError(f"obs: rgb expected (*B, 3, h, w), got {tuple(first.shape)}")
        batch = first.shape[:-3]
        views = {c: self._view(c, model, cams[c], batch, dtype) for c, model in zip(self.cameras, self.camera_models)}
        arms = {r: self._arm(a, r, robots[r], batch, dtype) for a, r in enumerate(self.robots)}
        out = Observation(views, arms)
        return out if device is None else out.to(device)

    def _view(self, name: str, model: str, cam: Mapping[str, Any], batch: torch.Size, dtype: torch.dtype | None) -> CameraView:
        where = f"obs['cameras'][{name!r}]"
        for key in ("rgb", "intrinsics", "extrinsics"):
            if key not in cam:
                raise ValueError(f"{where}: expected a {key!r} entry, got {sorted(cam)}")
        rgb = cam["rgb"]
        if not isinstance(rgb, Tensor) or rgb.dtype != torch.uint8:
            raise TypeError(f"{where}['rgb']: expected a uint8 tensor (*B, 3, h, w), got "
                            f"{getattr(rgb, 'dtype', type(rgb).__name__)}")
        _tensor(rgb, f"{where}['rgb']", (3, None, None), batch)
        h, w = rgb.shape[-2:]
        K = _tensor(cam["intrinsics"], f"{where}['intrinsics']", (3, 3), batch)
        M = _tensor(cam["extrinsics"], f"{where}['extrinsics']", (4, 4), batch)
        dist = cam.get("distortion")
        if dist is not None:
            dist = _tensor(dist, f"{where}['distortion']", (4,), batch)
        dist = None if dist is None or model != "fisheye" else dist.to(dtype)
        try:
            camera = camera_from_parameters(model, K.to(dtype), dist, width=int(w), height=int(h))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        M = M.to(dtype)
        try:  # re-orthonormalized: float32 storage (looked up at call time: raven.export swaps it while tracing)
            extrinsics = SE3(groups.project_to_so3(M[..., :3, :3]), M[..., :3, 3])
        except ValueError as exc:
            raise ValueError(f"{where}['extrinsics']: expected a rigid camera-to-world transform: {exc}") from None
        return CameraView(rgb, camera, extrinsics)

    def _arm(self, index: int, name: str, rob: Mapping[str, Any], batch: torch.Size, dtype: torch.dtype | None) -> ArmState:
        where = f"obs['robots'][{name!r}]"
        for key in ("eef_pos", "eef_quat_wxyz", "gripper"):
            if key not in rob:
                raise ValueError(f"{where}: expected an {key!r} entry, got {sorted(rob)}")
        G = None if self.gripper_dims is None else self.gripper_dims[index]
        grip = _tensor(rob["gripper"], f"{where}['gripper']", (G,), batch)
        pos = _tensor(rob["eef_pos"], f"{where}['eef_pos']", (3,), batch).to(dtype)
        quat = _tensor(rob["eef_quat_wxyz"], f"{where}['eef_quat_wxyz']", (4,), batch).to(dtype)
        try:
            pose = pose_from_pos_quat_wxyz(pos, quat)
        except ValueError as exc:
            raise ValueError(f"{where}: expected a finite position and a non-zero quaternion: {exc}") from None
        return ArmState(pose, grip.to(dtype))
