"""Generate the figures of the docs that are drawn from code (the docs build does not run this).

Usage (from the repository root)::

    PYTHONPATH=. python docs/make_figures.py

Writes ``docs/_static/ray_frames.png``: the ray frames (one SE(3) pose per feature-map cell) of a
pinhole camera and of a Kannala-Brandt fisheye camera with a field of view beyond 180 degrees.
The file is written atomically (temporary file, fsync, ``os.replace``).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from geotok.cameras import FisheyeCamera, PinholeCamera  # noqa: E402
from geotok.groups import SE3  # noqa: E402
from geotok.groups.so3 import rotvec_to_matrix  # noqa: E402
from geotok.plotting import plot_camera, plot_frames, plot_rays, set_axes_equal  # noqa: E402
from geotok.rays import cell_centers, ray_frames  # noqa: E402

OUT = Path(__file__).resolve().parent / "_static" / "ray_frames.png"


def camera_pose() -> SE3:
    """A camera looking along world +x (camera x = world -y, camera y = world -z), slightly tilted."""
    base = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=torch.float64)
    tilt = rotvec_to_matrix(torch.tensor([0.0, 0.25, 0.15], dtype=torch.float64))
    return SE3(tilt @ base, torch.zeros(3, dtype=torch.float64))


def draw(ax, camera, title: str, grid: tuple[int, int]) -> None:
    pose = camera_pose()
    frames = ray_frames(camera, pose, feature_size=grid)
    plot_camera(ax, camera, pose, scale=1.0, color="0.2", samples=48)
    px = cell_centers(camera.height, camera.width, *grid, dtype=torch.float64)
    d, _ = camera.unproject(px.reshape(-1, 2))
    plot_rays(ax, pose.translation, pose.transform_vectors(d), length=1.0)
    plot_frames(ax, frames, length=0.14, at_distance=1.0, linewidth=1.6)
    ends = pose.translation + pose.transform_vectors(d)
    set_axes_equal(ax, torch.cat([ends, pose.translation[None]]), margin=0.15)
    ax.view_init(elev=24, azim=-150)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.tick_params(labelsize=6)


def main() -> None:
    pinhole = PinholeCamera(fx=torch.tensor(40.0, dtype=torch.float64), fy=40.0, cx=31.5, cy=23.5, width=64, height=48)
    fisheye = FisheyeCamera(
        fx=torch.tensor(31.0, dtype=torch.float64), fy=31.0, cx=47.5, cy=35.5,
        distortion=torch.tensor([0.02, -0.003, 0.0, 0.0], dtype=torch.float64), width=96, height=72,
    )
    corner, _ = fisheye.unproject(torch.tensor([-0.5, -0.5], dtype=torch.float64))
    fov = 2 * math.degrees(math.acos(float(corner[2])))
    fig = plt.figure(figsize=(10, 4.8), dpi=130)
    draw(fig.add_subplot(1, 2, 1, projection="3d"), pinhole, "pinhole (77 deg horizontal FOV), 4 x 5 cells", (4, 5))
    draw(fig.add_subplot(1, 2, 2, projection="3d"), fisheye,
         f"Kannala-Brandt fisheye ({fov:.0f} deg diagonal FOV), 5 x 7 cells", (5, 7))
    fig.suptitle("Ray frames: z (blue) along the ray, x (red) along increasing u, y (green) = z x x", fontsize=11)
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=OUT.parent, prefix=".ray_frames.", suffix=".png")
    try:
        with os.fdopen(fd, "wb") as f:
            fig.savefig(f, format="png")
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600
        os.replace(tmp, OUT)
    except BaseException:
        os.unlink(tmp)
        raise
    plt.close(fig)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
