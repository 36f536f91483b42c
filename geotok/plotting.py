"""Matplotlib helpers that draw cameras, rays and token frames on a 3D ``Axes``.

matplotlib is imported lazily, inside the functions: ``import geotok.plotting`` needs no matplotlib.
Every function takes an ``Axes3D`` (``fig.add_subplot(projection="3d")``) and returns it.

Example:
    >>> import matplotlib.pyplot as plt  # doctest: +SKIP
    >>> ax = plt.figure().add_subplot(projection="3d")  # doctest: +SKIP
    >>> frames = ray_frames(camera, extrinsics, feature_size=(4, 5))  # doctest: +SKIP
    >>> plot_camera(ax, camera, extrinsics)  # doctest: +SKIP
    >>> plot_frames(ax, frames, length=0.1, at_distance=1.0)  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor

from geotok.cameras.base import CameraModel
from geotok.groups.se3 import SE3

__all__ = ["plot_camera", "plot_rays", "plot_frames", "set_axes_equal"]


def _np(x: Any, name: str, last: int = 3) -> np.ndarray:
    if isinstance(x, Tensor):
        x = x.detach().cpu().to(torch.float64).numpy()
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] != last:
        raise ValueError(f"{name} must have shape (..., {last}), got {arr.shape}")
    return arr.reshape(-1, last)


def _pose(extrinsics: Any, dtype: torch.dtype) -> SE3:
    if extrinsics is None:
        return SE3.identity(dtype=dtype)
    if isinstance(extrinsics, SE3):
        pose = extrinsics
    elif isinstance(extrinsics, (Tensor, np.ndarray)):
        pose = SE3.from_matrix(torch.as_tensor(extrinsics, dtype=dtype))
    else:
        raise TypeError(f"extrinsics: expected an SE3, a (4, 4) matrix or None, got {type(extrinsics).__name__}")
    if pose.shape != ():
        raise ValueError(f"extrinsics: expected a single pose (shape ()), got shape {tuple(pose.shape)}")
    return SE3.unchecked(pose.rotation.detach().cpu().to(dtype), pose.translation.detach().cpu().to(dtype))


def plot_camera(
    ax: Any,
    camera: CameraModel,
    extrinsics: Any = None,
    *,
    scale: float = 0.3,
    color: Any = "k",
    samples: int = 24,
    linewidth: float = 1.0,
    label: str | None = None,
) -> Any:
    """Draw a camera's frustum: the rays through the image border, cut at distance ``scale``.

    The border is sampled with ``samples`` points per edge, so a fisheye's curved (and, past 90
    degrees, backward-bent) field of view shows. Border pixels outside the model's valid domain are
    left out.

    Args:
        ax: a 3D ``Axes``.
        camera: a camera without batch dimensions.
        extrinsics: camera-to-world pose (OpenCV convention): ``SE3`` of shape ``()``, a ``(4, 4)``
            matrix or ``None`` (the camera frame).
        scale: distance from the camera centre at which the border is drawn.
        color: line colour.
        samples: border samples per image edge.
        linewidth: line width.
        label: legend label.
    """
    if not isinstance(camera, CameraModel):
        raise TypeError(f"camera: expected a geotok camera model, got {type(camera).__name__}")
    if len(camera.batch_shape):
        raise ValueError(f"plot_camera draws one camera; index the batch first (batch_shape {tuple(camera.batch_shape)})")
    dtype = torch.float64
    cam = camera.detach().to(device="cpu", dtype=dtype)
    pose = _pose(extrinsics, dtype)
    w, h = cam.width - 0.5, cam.height - 0.5
    t = torch.linspace(0.0, 1.0, samples, dtype=dtype)
    edges = [
        torch.stack([-0.5 + (w + 0.5) * t, torch.full_like(t, -0.5)], -1),
        torch.stack([torch.full_like(t, w), -0.5 + (h + 0.5) * t], -1),
        torch.stack([w - (w + 0.5) * t, torch.full_like(t, h)], -1),
        torch.stack([torch.full_like(t, -0.5), h - (h + 0.5) * t], -1),
    ]
    border = torch.cat(edges)
    d, valid = cam.unproject(border)
    pts = pose.transform_points(d * scale).numpy()
    valid_np = valid.numpy()
    centre = pose.translation.numpy()
    pts_masked = np.where(valid_np[:, None], pts, np.nan)
    ax.plot(pts_masked[:, 0], pts_masked[:, 1], pts_masked[:, 2], color=color, linewidth=linewidth, label=label)
    for i in range(4):
        j = i * samples
        if valid_np[j]:
            ax.plot(*np.stack([centre, pts[j]]).T, color=color, linewidth=linewidth)
    return ax


def plot_rays(
    ax: Any,
    origins: Any,
    directions: Any,
    *,
    length: float = 1.0,
    color: Any = "0.6",
    linewidth: float = 0.6,
    alpha: float = 0.8,
) -> Any:
    """Draw rays as segments ``origin -> origin + length * direction``.

    Args:
        ax: a 3D ``Axes``.
        origins: ``(..., 3)`` (broadcast against ``directions``) or a single ``(3,)`` origin.
        directions: ``(..., 3)`` unit directions.
        length: segment length.
        color: line colour.
        linewidth: line width.
        alpha: opacity.
    """
    d = _np(directions, "directions")
    o = _np(origins, "origins")
    o = np.broadcast_to(o, d.shape) if len(o) == 1 else o
    if o.shape != d.shape:
        raise ValueError(f"origins {o.shape} and directions {d.shape} must have the same number of rays")
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    segments = np.stack([o, o + length * d], axis=1)
    ax.add_collection3d(Line3DCollection(segments, colors=color, linewidths=linewidth, alpha=alpha))
    return ax


def plot_frames(
    ax: Any,
    frames: SE3,
    *,
    length: float = 0.05,
    at_distance: float = 0.0,
    colors: Sequence[Any] = ("tab:red", "tab:green", "tab:blue"),
    linewidth: float = 1.5,
) -> Any:
    """Draw token frames as RGB axes (x red, y green, z blue).

    Ray frames all share the camera centre as their origin; ``at_distance`` draws each frame displaced
    along its own z axis (its ray) so that they can be told apart.

    Args:
        ax: a 3D ``Axes``.
        frames: poses of any batch shape (frame-to-world).
        length: length of the drawn axes.
        at_distance: displacement of each drawn frame along its z axis.
        colors: colours of the x, y and z axes.
        linewidth: line width.
    """
    if not isinstance(frames, SE3):
        raise TypeError(f"frames: expected an SE3, got {type(frames).__name__}")
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    R = frames.rotation.detach().cpu().to(torch.float64).reshape(-1, 3, 3).numpy()
    t = frames.translation.detach().cpu().to(torch.float64).reshape(-1, 3).numpy()
    base = t + at_distance * R[:, :, 2]
    for axis in range(3):
        segments = np.stack([base, base + length * R[:, :, axis]], axis=1)
        ax.add_collection3d(Line3DCollection(segments, colors=colors[axis], linewidths=linewidth))
    return ax


def set_axes_equal(ax: Any, points: Any | None = None, margin: float = 0.05) -> Any:
    """Give the three axes the same scale (and, with ``points`` ``(..., 3)``, fit them around the points)."""
    if points is not None:
        p = _np(points, "points")
        p = p[np.isfinite(p).all(-1)]
        lo, hi = p.min(0), p.max(0)
    else:
        lo = np.array([ax.get_xlim3d()[0], ax.get_ylim3d()[0], ax.get_zlim3d()[0]])
        hi = np.array([ax.get_xlim3d()[1], ax.get_ylim3d()[1], ax.get_zlim3d()[1]])
    centre = (lo + hi) / 2
    radius = (hi - lo).max() / 2 * (1 + margin)
    if not radius > 0:  # a single point
        radius = 1.0
    ax.set_xlim3d(centre[0] - radius, centre[0] + radius)
    ax.set_ylim3d(centre[1] - radius, centre[1] + radius)
    ax.set_zlim3d(centre[2] - radius, centre[2] + radius)
    try:
        ax.set_box_aspect((1, 1, 1))
    except AttributeError:  # matplotlib < 3.3
        pass
    return ax
