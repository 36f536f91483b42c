"""Camera parameters and images from a robosuite / MuJoCo simulation, in the project's conventions.

Conventions (see ``DESIGN.md`` and ``docs/conventions.rst``):

- **Intrinsics** ``K`` (3, 3), pinhole, square pixels: ``f = 0.5 H / tan(fovy / 2)`` and the principal point
  ``((W - 1) / 2, (H - 1) / 2)``: pixel centres sit at integer coordinates (OpenCV). robosuite's own
  ``get_camera_intrinsic_matrix`` puts it at ``(W / 2, H / 2)``, half a pixel off in this convention.
- **Extrinsics** (4, 4): camera-to-world, OpenCV camera frame (x right, y down, z forward), from
  ``robosuite.utils.camera_utils.get_camera_extrinsic_matrix`` which already applies the MuJoCo (OpenGL) to OpenCV
  axis flip ``diag(1, -1, -1)``: it is not flipped again here.
- **Images**: row 0 is the top (OpenCV orientation); MuJoCo renders bottom row first, so rows are flipped here.

The robomimic / MimicGen importer reuses these functions, so a re-rendered dataset and a collected one agree.
Projection is geotok's: ``camera_from_parameters(...).project(SE3.from_matrix(extrinsics).inverse().transform_points(x))``.
"""

from __future__ import annotations

from typing import Any, Callable, TypeVar

import numpy as np

T = TypeVar("T")

__all__ = [
    "CORRUPT_FRAME_THRESHOLD",
    "RenderError",
    "run_with_render_retries",
    "camera_extrinsics",
    "camera_intrinsics",
    "camera_names_in_model",
    "camera_parameters",
    "frame_roughness",
    "is_corrupted_frame",
    "render_rgb",
    "render_segmentation",
]

#: Mean absolute difference between neighbouring pixels above which a frame is taken for pure noise. Normal
#: rendered frames score 1-5, noise frames (seen rarely with EGL on Mesa llvmpipe) score far above.
CORRUPT_FRAME_THRESHOLD: float = 40.0


class RenderError(RuntimeError):
    """Every re-render of a camera's frame came out corrupted: the render context is broken.

    Evaluation and collection rebuild their environment and run the seeded episode again
    (:func:`run_with_render_retries`).
    """


def run_with_render_retries(run: Callable[[int], T], rebuild: Callable[[], None], retries: int,
                            episode: str | None = None) -> tuple[T, int]:
    """``run()`` an episode; after a :class:`RenderError`, ``rebuild()`` the environment and run it again.

    Args:
        run: ``run(attempt)`` runs the seeded episode in the current environment (``attempt``: 0, then the
            rerun's number; what a failed try left is discarded).
        rebuild: closes the broken environment and builds a new one for ``run`` to use.
        retries: how many reruns at most (0: none).
        episode: names the episode in the final error (``"seed 100001 (episode 1)"``), so that it can be
            run again on its own.

    Returns:
        ``run``'s result and how many reruns it took.

    Raises:
        RenderError: the episode could not be rendered in ``retries + 1`` environments (its message starts
            with ``episode`` and the number of environments tried when ``episode`` is given).
    """
    for attempt in range(retries + 1):
        try:
            return run(attempt), attempt
        except RenderError as exc:
            if attempt < retries:
                rebuild()
            elif episode is None:
                raise
            else:
                raise RenderError(f"{episode}, in {retries + 1} environments: {exc}") from exc
    raise AssertionError("unreachable")  # the loop returns or raises


def _check_size(height: Any, width: Any) -> tuple[int, int]:
    for name, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise TypeError(f"{name} must be an int, got {type(value).__name__}")
        if value <= 0:
            raise ValueError(f"{name} must be a positive number of pixels, got {value}")
    return int(height), int(width)


def camera_names_in_model(sim: Any) -> list[str]:
    """Names of all cameras defined in the simulation's model."""
    model = sim.model
    return [model.camera_id2name(i) for i in range(model.ncam)]


def _camera_id(sim: Any, name: str) -> int:
    if not isinstance(name, str):
        raise TypeError(f"camera_name must be a str, got {type(name).__name__}")
    names = camera_names_in_model(sim)
    if name not in names:
        raise ValueError(f"camera_name {name!r} is not a camera of this model; available: {names}")
    return names.index(name)


def camera_intrinsics(sim: Any, camera_name: str, height: int, width: int) -> np.ndarray:
    """Pinhole intrinsics of a MuJoCo camera rendered at ``height x width``.

    Args:
        sim: robosuite ``MjSim`` (``env.sim``).
        camera_name: name of the camera in the model.
        height: image height in pixels.
        width: image width in pixels.

    Returns:
        float64 (3, 3) ``[[f, 0, (W-1)/2], [0, f, (H-1)/2], [0, 0, 1]]`` with ``f = 0.5 H / tan(fovy / 2)``.
    """
    height, width = _check_size(height, width)
    cam_id = _camera_id(sim, camera_name)
    fovy = float(sim.model.cam_fovy[cam_id])
    f = 0.5 * height / np.tan(np.deg2rad(fovy) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]], dtype=np.float64)


def camera_extrinsics(sim: Any, camera_name: str) -> np.ndarray:
    """Camera-to-world pose (OpenCV camera frame) of a MuJoCo camera at the sim's current state.

    Reads ``sim.data.cam_xpos`` / ``cam_xmat``, which MuJoCo updates in ``mj_forward`` / ``mj_step``: wrist
    cameras move with the arm, so call this at every step.

    Returns:
        float64 (4, 4) ``[[R, t], [0, 1]]``: the columns of ``R`` are the camera's x (right), y (down) and z
        (optical axis, forward) axes in world coordinates; ``t`` is the optical centre in the world.
    """
    from robosuite.utils.camera_utils import get_camera_extrinsic_matrix

    _camera_id(sim, camera_name)
    # already OpenCV (robosuite right-multiplies diag(1, -1, -1, 1)): do not flip again
    T = np.asarray(get_camera_extrinsic_matrix(sim, camera_name), dtype=np.float64).copy()
    T[3] = (0.0, 0.0, 0.0, 1.0)
    return T


def camera_parameters(sim: Any, camera_names: list[str], height: int, width: int) -> dict[str, dict[str, Any]]:
    """Camera parameters for several cameras, in the layout of the RAVEN observation dict (without ``rgb``).

    Returns:
        A dict per camera name with ``"intrinsics"`` float64 (3, 3), ``"extrinsics"`` float64 (4, 4),
        ``"model"`` = ``"pinhole"`` and ``"distortion"`` = ``None``.
    """
    return {
        name: {
            "intrinsics": camera_intrinsics(sim, name, height, width),
            "extrinsics": camera_extrinsics(sim, name),
            "model": "pinhole",
            "distortion": None,
        }
        for name in camera_names
    }


def frame_roughness(rgb: np.ndarray) -> float:
    """Mean absolute difference between horizontally and vertically neighbouring pixels (all channels).

    Args:
        rgb: uint8 (H, W, 3) image.

    Returns:
        A float: 1-5 for normal rendered frames, far above :data:`CORRUPT_FRAME_THRESHOLD` for pure noise.
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[-1] != 3:
        raise ValueError(f"rgb must have shape (H, W, 3), got {img.shape}")
    img = img.astype(np.int16)
    terms = []
    if img.shape[1] > 1:
        terms.append(np.abs(np.diff(img, axis=1)).mean())
    if img.shape[0] > 1:
        terms.append(np.abs(np.diff(img, axis=0)).mean())
    return float(np.mean(terms)) if terms else 0.0


def is_corrupted_frame(rgb: np.ndarray, threshold: float = CORRUPT_FRAME_THRESHOLD) -> bool:
    """Whether a rendered frame looks like pure noise (see :func:`frame_roughness`)."""
    return frame_roughness(rgb) > threshold


def _make_render_context_current(sim: Any) -> None:
    """Make ``sim``'s offscreen GL context current again before a re-render.

    robosuite makes a context current only when it creates it, and renders into whatever context is
    current. In a process that built several simulators (a seeded reset rebuilds the model and its
    context; tests build many environments), another, possibly freed, context can be current: the
    frames then come out as noise until this one is made current again.
    """
    context = getattr(sim, "_render_context_offscreen", None)
    gl_ctx = getattr(context, "gl_ctx", None)
    if gl_ctx is not None:
        gl_ctx.make_current()


def render_rgb(
    sim: Any,
    camera_name: str,
    height: int,
    width: int,
    *,
    max_retries: int = 3,
    threshold: float = CORRUPT_FRAME_THRESHOLD,
    renderer: Any = None,
) -> np.ndarray:
    """Render one camera in OpenCV orientation (row 0 at the top), re-rendering corrupted (noise) frames.

    Args:
        sim: robosuite ``MjSim`` with an offscreen render context.
        camera_name: camera to render.
        height: image height in pixels.
        width: image width in pixels.
        max_retries: how many times a corrupted frame is rendered again before giving up.
        threshold: noise threshold of :func:`is_corrupted_frame`.
        renderer: optional callable ``(camera_name, height, width) -> uint8 (H, W, 3)`` in OpenGL orientation
            (bottom row first) used instead of ``sim.render``; tests use it to inject noise frames.

    Returns:
        uint8 (H, W, 3), contiguous.

    Raises:
        RenderError: if every attempt gave a corrupted frame.
    """
    height, width = _check_size(height, width)
    _camera_id(sim, camera_name)
    if max_retries < 0:
        raise ValueError(f"max_retries must be >= 0, got {max_retries}")

    def _render() -> np.ndarray:
        if renderer is not None:
            return np.asarray(renderer(camera_name, height, width))
        return sim.render(camera_name=camera_name, height=height, width=width)

    roughness = 0.0
    for attempt in range(max_retries + 1):
        if attempt:  # also with a ``renderer``: the environment's renderer wraps ``sim.render`` to count frames
            _make_render_context_current(sim)
        img = _render()
        roughness = frame_roughness(img)
        if roughness <= threshold:
            return np.ascontiguousarray(img[::-1])
    raise RenderError(
        f"camera {camera_name!r}: {max_retries + 1} rendered frames in a row were corrupted "
        f"(neighbour difference {roughness:.1f} > {threshold})"
    )


def render_segmentation(sim: Any, camera_name: str, height: int, width: int) -> np.ndarray:
    """Render a geom-id segmentation image in OpenCV orientation.

    Returns:
        int32 (H, W): the MuJoCo geom id seen at each pixel, -1 where no geom is seen.
    """
    height, width = _check_size(height, width)
    _camera_id(sim, camera_name)
    seg = sim.render(camera_name=camera_name, height=height, width=width, segmentation=True)
    # seg[..., 0] is the object type, seg[..., 1] the object id; keep geoms (mjOBJ_GEOM = 5)
    import mujoco

    geom_ids = np.where(seg[..., 0] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 1], -1).astype(np.int32)
    return np.ascontiguousarray(geom_ids[::-1])
