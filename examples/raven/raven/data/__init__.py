"""Multi-camera episode datasets for RAVEN: format, storage, sampling, import.

- :mod:`raven.data.format`     in-memory :class:`Episode` and its streams, with validation
- :mod:`raven.data.layout`     the dataset directory on disk: file, group and field names, errors
- :mod:`raven.data.writer`     :class:`DatasetWriter`, :func:`write_episode`: episodes to HDF5 files, atomically
- :mod:`raven.data.reader`     :class:`EpisodeDataset`, :func:`read_episode`: HDF5 files back, checked
- :mod:`raven.data.sampler`    :class:`SequenceDataset` training samples, :func:`split_episodes`
- :mod:`raven.data.transforms` crops and resizes of an observation step (geotok's image operations)
- :mod:`raven.data.robomimic_import` robomimic / MimicGen HDF5 -> this format (needs robosuite)

The sampler and the transforms (and with them torch and geotok) are imported on first use of
:class:`SequenceDataset`, :func:`split_episodes`, :func:`center_crop_observation` or
:func:`resize_observation`, so writers (collection, recording) start quickly.
"""

from typing import Any

from .format import (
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
from .layout import DatasetFormatError, MissingCameraParametersError
from .reader import EpisodeDataset, read_episode
from .writer import DatasetMeta, DatasetWriter, EpisodeRecorder, write_episode

__all__ = [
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
    "resize_observation",
]


def __getattr__(name: str) -> Any:
    if name in ("SequenceDataset", "split_episodes"):
        from . import sampler

        globals().update(SequenceDataset=sampler.SequenceDataset, split_episodes=sampler.split_episodes)
        return globals()[name]
    if name in ("center_crop_observation", "resize_observation"):
        from . import transforms

        globals().update(center_crop_observation=transforms.center_crop_observation,
                         resize_observation=transforms.resize_observation)
        return globals()[name]
    raise AttributeError(f"module 'raven.data' has no attribute {name!r}")
