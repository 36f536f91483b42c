"""The on-disk layout of a RAVEN dataset directory: its file, group and field names, and its errors.

Layout of a dataset directory::

    meta.json                      format, version, task, cameras (model, size), robots, control frequency,
                                   free-form metadata, and an index of the episodes (file, steps)
    episodes/episode_000000.h5     one file per episode, each written atomically
    episodes/episode_000001.h5
    ...

Layout of one episode file (``T`` steps)::

    attrs: format, format_version, num_steps, metadata (JSON text)
    cameras/<name>/rgb          uint8[T, H, W, 3]   chunked one frame per chunk, gzip (or lzf) compressed
    cameras/<name>/intrinsics   float64[T, 3, 3]
    cameras/<name>/extrinsics   float64[T, 4, 4]    camera-to-world, OpenCV camera frame
    cameras/<name>/distortion   float64[T, 4]       zeros unless model == "fisheye"
        attrs: model, image_convention="opencv", pixel_center="integer"
    robots/<name>/{eef_pos [T, 3], eef_quat_wxyz [T, 4], gripper [T, G]}
    actions/<name>/{target_pos [T, 3], target_quat_wxyz [T, 4], gripper [T, 1]}

:mod:`raven.data.writer` writes this layout, :mod:`raven.data.reader` reads and checks it; the values inside
follow :mod:`raven.data.format`.
"""

from __future__ import annotations

import re
from typing import Any

from ..errors import DatasetError

__all__ = [
    "ACTION_FIELDS",
    "CAMERA_PARAM_FIELDS",
    "CLAIM_DIR",
    "EPISODE_DIR",
    "EPISODE_KEY",
    "EPISODE_PATTERN",
    "META_FILE",
    "ROBOT_FIELDS",
    "TMP_PREFIX",
    "DatasetFormatError",
    "MissingCameraParametersError",
    "h5py_module",
]

#: the dataset's description and episode index, at the top of the directory
META_FILE = "meta.json"
#: the folder of the episode files
EPISODE_DIR = "episodes"
#: the pattern of an episode file's name (``episode_`` and its index, at least six digits)
EPISODE_PATTERN = re.compile(r"^episode_(\d{6,})\.h5$")
#: datasets of ``robots/<name>/``
ROBOT_FIELDS = ("eef_pos", "eef_quat_wxyz", "gripper")
#: datasets of ``actions/<name>/``
ACTION_FIELDS = ("target_pos", "target_quat_wxyz", "gripper")
#: the camera parameters an episode file must hold per camera (besides ``rgb``)
CAMERA_PARAM_FIELDS = ("intrinsics", "extrinsics")
#: prefix of the hidden temporary files of a writer (readers ignore them)
TMP_PREFIX = ".tmp-"
#: episode metadata field naming what an episode is (``"seed:12"``, ``"demo:<file>:demo_3"``): a dataset holds
#: at most one episode per key, whatever the number of writers
EPISODE_KEY = "episode_key"
#: the folder of the writers' claims on episode keys
CLAIM_DIR = ".claims"


class DatasetFormatError(DatasetError):
    """A file or directory is not a (readable) RAVEN episode dataset."""


class MissingCameraParametersError(DatasetFormatError):
    """A camera stream has images but lacks its intrinsics or extrinsics."""


def h5py_module() -> Any:
    """The ``h5py`` module, imported on first use (with an install hint when it is missing)."""
    try:
        import h5py
    except ImportError as exc:  # pragma: no cover - h5py is a dependency of the raven extra
        raise ImportError("raven.data needs h5py: pip install 'geotok[raven]'") from exc
    return h5py
