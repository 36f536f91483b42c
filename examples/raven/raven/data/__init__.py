"""Multi-camera episode datasets for RAVEN: format, storage, sampling, import.

- :mod:`raven.data.format`     in-memory :class:`Episode` and its streams, with validation
- :mod:`raven.data.storage`    HDF5 files on disk: :class:`DatasetWriter`, :class:`EpisodeDataset`
- :mod:`raven.data.sampler`    :class:`SequenceDataset` training samples, :func:`split_episodes`
- :mod:`raven.data.transforms` crops and resizes that update the intrinsics
- :mod:`raven.data.robomimic_import` robomimic / MimicGen HDF5 -> this format (needs robosuite)

The sampler (and with it torch) is imported on first use of :class:`SequenceDataset` or
:func:`split_episodes`, so writers (collection, recording) start quickly.
"""

from typing import Any

from .format import (
    CAMERA_MODELS,
    FORMAT_NAME,
    FORMAT_VERSION,
    IMAGE_CONVENTION,
    PIXEL_CENTER,
    ActionStream,
    CameraStream,
    Episode,
    EpisodeBuilder,
    RobotStream,
)
from .storage import (
    DatasetFormatError,
    DatasetMeta,
    DatasetWriter,
    EpisodeDataset,
    EpisodeRecorder,
    MissingCameraParametersError,
    read_episode,
    write_episode,
)
from .transforms import center_crop_observation, crop_intrinsics, resize_intrinsics, resize_observation

__all__ = [
    "CAMERA_MODELS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "IMAGE_CONVENTION",
    "PIXEL_CENTER",
    "ActionStream",
    "CameraStream",
    "Episode",
    "EpisodeBuilder",
    "RobotStream",
    "SequenceDataset",
    "split_episodes",
    "DatasetFormatError",
    "DatasetMeta",
    "DatasetWriter",
    "EpisodeDataset",
    "EpisodeRecorder",
    "MissingCameraParametersError",
    "read_episode",
    "write_episode",
    "center_crop_observation",
    "crop_intrinsics",
    "resize_intrinsics",
    "resize_observation",
]


def __getattr__(name: str) -> Any:
    if name in ("SequenceDataset", "split_episodes"):
        from . import sampler

        globals().update(SequenceDataset=sampler.SequenceDataset, split_episodes=sampler.split_episodes)
        return globals()[name]
    raise AttributeError(f"module 'raven.data' has no attribute {name!r}")
