"""Viewpoint perturbation (the paper's Table 3): move a camera around the scene at every reset.

The camera is rotated about a pivot point in the scene (by default the point where its optical axis meets
the table plane): ``yaw`` about the world z axis through the pivot, ``pitch`` about the horizontal axis
through the pivot that is perpendicular to the viewing direction. The camera keeps looking at the pivot.
The paper samples within +-20 degrees of pitch and +-40 degrees of yaw around the original viewpoint,
both when collecting demonstrations and at evaluation; the policy reads the new extrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from raven.sim.cameras import camera_extrinsics

__all__ = ["ViewpointRange", "orbit_pose", "optical_axis_pivot", "set_camera_pose", "CameraPerturber", "work_surface_height",
           "agentview_perturber"]

# MuJoCo (OpenGL) camera axes vs OpenCV: x same, y and z flipped.
_CV_TO_GL = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class ViewpointRange:
    """Uniform sampling ranges in degrees (symmetric: yaw in [-yaw_deg, yaw_deg])."""

    yaw_deg: float = 40.0
    pitch_deg: float = 20.0

    def sample(self, rng: np.random.Generator) -> tuple[float, float]:
        """Draw ``(yaw, pitch)`` in radians."""
        yaw = rng.uniform(-self.yaw_deg, self.yaw_deg)
        pitch = rng.uniform(-self.pitch_deg, self.pitch_deg)
        return float(np.deg2rad(yaw)), float(np.deg2rad(pitch))


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def optical_axis_pivot(camera_to_world: np.ndarray, plane_height: float) -> np.ndarray:
    """Point where the camera's optical axis (OpenCV +z) meets the horizontal plane ``z = plane_height``.

    Args:
        camera_to_world: (4, 4) OpenCV camera-to-world pose.
        plane_height: world z of the plane (e.g. the table top).

    Returns:
        (3,) world point.
    """
    origin = camera_to_world[:3, 3]
    direction = camera_to_world[:3, 2]
    if abs(direction[2]) < 1e-6:
        raise ValueError("camera_to_world: the optical axis is parallel to the plane; give the pivot explicitly")
    s = (plane_height - origin[2]) / direction[2]
    if s <= 0:
        raise ValueError("camera_to_world: the plane is behind the camera; give the pivot explicitly")
    return origin + s * direction


def orbit_pose(camera_to_world: np.ndarray, pivot: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """Rotate a camera pose about ``pivot``: pitch about the horizontal axis perpendicular to the view, then yaw about world z.

    Args:
        camera_to_world: (4, 4) OpenCV camera-to-world pose.
        pivot: (3,) world point that stays fixed (and in view).
        yaw: radians about the world z axis.
        pitch: radians; positive tilts the camera up over the pivot (raises it).

    Returns:
        (4, 4) the new camera-to-world pose.
    """
    pose = np.asarray(camera_to_world, dtype=np.float64)
    pivot = np.asarray(pivot, dtype=np.float64)
    view = pivot - pose[:3, 3]
    horizontal = np.cross(view, np.array([0.0, 0.0, 1.0]))
    if np.linalg.norm(horizontal) < 1e-9:
        horizontal = pose[:3, 0].copy()
    rotation = _axis_angle(np.array([0.0, 0.0, 1.0]), yaw) @ _axis_angle(horizontal, pitch)
    out = np.eye(4)
    out[:3, :3] = rotation @ pose[:3, :3]
    out[:3, 3] = rotation @ (pose[:3, 3] - pivot) + pivot
    return out


def set_camera_pose(sim: Any, camera_name: str, camera_to_world: np.ndarray) -> None:
    """Place a MuJoCo camera whose parent is the world body at an OpenCV camera-to-world pose."""
    from scipy.spatial.transform import Rotation

    cam_id = sim.model.camera_name2id(camera_name)
    if int(sim.model.cam_bodyid[cam_id]) != 0:
        raise ValueError(f"camera_name {camera_name!r} is attached to a moving body; only world cameras can be orbited")
    rotation_gl = np.asarray(camera_to_world)[:3, :3] @ _CV_TO_GL
    x, y, z, w = Rotation.from_matrix(rotation_gl).as_quat()
    sim.model.cam_pos[cam_id] = np.asarray(camera_to_world)[:3, 3]
    sim.model.cam_quat[cam_id] = np.array([w, x, y, z])
    sim.forward()


class CameraPerturber:
    """Remembers a world camera's original pose and re-places it at a random orbit on demand.

    Args:
        sim: robosuite ``MjSim``.
        camera_name: the camera to move (e.g. ``"agentview"``).
        viewpoint_range: sampling ranges.
        plane_height: z of the table top, to find the pivot on the optical axis.
    """

    def __init__(self, sim: Any, camera_name: str, viewpoint_range: ViewpointRange, plane_height: float) -> None:
        self.camera_name = camera_name
        self.viewpoint_range = viewpoint_range
        self.original = camera_extrinsics(sim, camera_name)
        self.pivot = optical_axis_pivot(self.original, plane_height)

    def perturb(self, sim: Any, rng: np.random.Generator) -> tuple[float, float]:
        """Move the camera to a freshly sampled viewpoint; returns ``(yaw, pitch)`` in radians."""
        yaw, pitch = self.viewpoint_range.sample(rng)
        set_camera_pose(sim, self.camera_name, orbit_pose(self.original, self.pivot, yaw, pitch))
        return yaw, pitch

    def restore(self, sim: Any) -> None:
        """Put the camera back at its original pose."""
        set_camera_pose(sim, self.camera_name, self.original)


def work_surface_height(robosuite_env: Any) -> float:
    """Height (world z, metres) of the surface the task's objects rest on: the table top (``table_offset``) of
    the table tasks, the bins' floor level (``bin1_pos``) of the pick-and-place tasks."""
    for attr in ("table_offset", "bin1_pos"):
        value = getattr(robosuite_env, attr, None)
        if value is not None:
            return float(np.asarray(value, dtype=np.float64)[2])
    raise ValueError(f"robosuite_env: {type(robosuite_env).__name__} has neither table_offset nor bin1_pos; "
                     "pass the pivot plane's height to CameraPerturber yourself")


def agentview_perturber(env: Any, viewpoint_range: ViewpointRange | None = None) -> CameraPerturber:
    """The paper's viewpoint perturbation of a :class:`~raven.sim.env.RavenSimEnv`: its ``agentview`` camera,
    orbited about the point where its optical axis meets the task's work surface."""
    return CameraPerturber(env.sim, "agentview", viewpoint_range or ViewpointRange(),
                           plane_height=work_surface_height(env.env))
