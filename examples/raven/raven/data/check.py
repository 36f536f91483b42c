"""Checking a dataset's episode files, and quarantining the damaged ones.

Three levels, each a superset of the one before:

- **structure** (every open, :func:`raven.data.reader.check_episode_structure`): the groups, datasets and
  attributes of the format exist;
- **values** (:func:`check_episode_values`, when a dataset is opened): every low-dimensional stream and
  camera parameter has the right shape, is finite, quaternions have unit norm, extrinsics are rigid and
  intrinsics are upper triangular with positive focal lengths, and all streams have ``num_steps`` rows
  (what :mod:`raven.data.format` checks when an episode is written, checked again because files can be
  edited or damaged after writing);
- **deep** (:func:`check_episode_file` with ``deep=True``, ``check_dataset.py --deep``): every RGB chunk
  is read and decompressed, so bytes damaged inside a file are found before training, not hours in.

:func:`check_dataset` reports the problems of a whole directory; :func:`repair_dataset` moves the damaged
files to ``quarantine/`` (never deletes them) and rewrites ``meta.json`` from the remaining files.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError
from .format import (
    QUAT_NORM_TOL,
    _check_finite,
    _check_intrinsics,
    _check_rigid,
    _check_shape,
)

__all__ = [
    "QUARANTINE_DIR",
    "EpisodeProblem",
    "DatasetReport",
    "check_episode_values",
    "check_episode_file",
    "check_dataset",
    "repair_dataset",
    "open_episode_file",
]

QUARANTINE_DIR = "quarantine"
_HINT = "run `python examples/raven/check_dataset.py {root} --repair` to move it to quarantine/"


def _h5py() -> Any:
    import h5py

    return h5py


def open_episode_file(path: Path, where: str) -> Any:
    """``h5py.File(path, "r")``, with a damaged or truncated file reported as a :class:`DatasetError` naming it."""
    try:
        return _h5py().File(path, "r")
    except FileNotFoundError:
        raise DatasetError(f"{where}: the episode file is missing (deleted while the dataset was open?)", path) from None
    except OSError as exc:
        raise DatasetError(f"{where}: damaged or truncated episode file, not readable as HDF5 ({exc})", path) from None


def _unit_quats(name: str, q: np.ndarray) -> None:
    norm = np.linalg.norm(q, axis=-1)
    dev = np.abs(norm - 1.0)
    if dev.size and dev.max() > QUAT_NORM_TOL:
        i = int(np.argmax(dev))
        raise ValueError(f"{name}: expected unit quaternions (w, x, y, z), step {i} has norm {norm[i]:.6g}")


def check_episode_values(f: Any, where: str) -> None:
    """Check every low-dimensional stream and camera parameter of an open episode file (not the images).

    Args:
        f: an open ``h5py.File`` whose structure was checked.
        where: the file's name in messages.

    Raises:
        DatasetError: naming the file and the field (``robots/robot0/gripper``, ...) and what is wrong.
    """
    try:
        T = int(f.attrs["num_steps"])
        for group, fields in (("robots", ("eef_pos", "eef_quat_wxyz", "gripper")),
                              ("actions", ("target_pos", "target_quat_wxyz", "gripper"))):
            for arm, g in f[group].items():
                for k in fields:
                    name = f"{group}/{arm}/{k}"
                    a = np.asarray(g[k][()], dtype=np.float64)
                    width = {"eef_pos": 3, "target_pos": 3, "eef_quat_wxyz": 4, "target_quat_wxyz": 4}.get(k)
                    if group == "actions" and k == "gripper":
                        width = 1
                    _check_shape(name, a, (T, width))
                    _check_finite(name, a)
                    if k.endswith("quat_wxyz"):
                        _unit_quats(name, a)
        for cam, g in f["cameras"].items():
            rgb = g["rgb"]
            if rgb.ndim != 4 or rgb.shape[0] != T or rgb.shape[3] != 3:
                raise ValueError(f"cameras/{cam}/rgb: expected shape ({T}, H, W, 3), got {tuple(rgb.shape)}")
            K = np.asarray(g["intrinsics"][()], dtype=np.float64)
            _check_shape(f"cameras/{cam}/intrinsics", K, (T, 3, 3))
            _check_finite(f"cameras/{cam}/intrinsics", K)
            _check_intrinsics(f"cameras/{cam}/intrinsics", K)
            E = np.asarray(g["extrinsics"][()], dtype=np.float64)
            _check_shape(f"cameras/{cam}/extrinsics", E, (T, 4, 4))
            _check_finite(f"cameras/{cam}/extrinsics", E)
            _check_rigid(f"cameras/{cam}/extrinsics", E)
            if "distortion" in g:
                D = np.asarray(g["distortion"][()], dtype=np.float64)
                _check_shape(f"cameras/{cam}/distortion", D, (T, 4))
                _check_finite(f"cameras/{cam}/distortion", D)
        json.loads(f.attrs.get("metadata", "{}"))
    except DatasetError:
        raise
    except (ValueError, TypeError, KeyError) as exc:
        raise DatasetError(f"{where}: {exc}", getattr(f, "filename", None)) from None
    except OSError as exc:  # a damaged chunk of a low-dimensional dataset
        raise DatasetError(f"{where}: damaged data inside the file ({exc})", getattr(f, "filename", None)) from None


def _read_all_frames(f: Any, where: str) -> None:
    for cam, g in f["cameras"].items():
        ds = g["rgb"]
        try:
            for t in range(ds.shape[0]):
                ds[t]
        except OSError as exc:
            raise DatasetError(f"{where}: damaged image data in cameras/{cam}/rgb at frame {t} ({exc})",
                               getattr(f, "filename", None)) from None


@dataclass
class EpisodeProblem:
    """One unusable episode file: its path relative to the dataset and what is wrong."""

    file: str
    reason: str


@dataclass
class DatasetReport:
    """What :func:`check_dataset` found.

    Attributes:
        root: the dataset directory.
        checked: number of episode files checked.
        problems: the damaged or invalid files.
        quarantined: files moved to ``quarantine/`` (by :func:`repair_dataset`).
    """

    root: Path
    checked: int = 0
    problems: list[EpisodeProblem] = field(default_factory=list)
    quarantined: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        """A few lines for a terminal."""
        lines = [f"{self.root}: {self.checked} episode files checked, {len(self.problems)} with problems"]
        lines += [f"  {p.file}: {p.reason}" for p in self.problems]
        if self.quarantined:
            lines.append(f"  moved to {QUARANTINE_DIR}/: {', '.join(self.quarantined)}")
        return "\n".join(lines)


def check_episode_file(path: str | os.PathLike, where: str | None = None, *, deep: bool = False) -> None:
    """Check one episode file: readable, structure, values, and with ``deep`` every image chunk.

    Raises:
        DatasetError: naming the file and what is wrong.
    """
    from .layout import DatasetFormatError
    from .reader import check_episode_structure

    path = Path(path)
    where = where or path.name
    f = open_episode_file(path, where)
    try:
        try:
            check_episode_structure(f, where)
        except DatasetFormatError as exc:
            raise DatasetError(str(exc), path) from None
        check_episode_values(f, where)
        if deep:
            _read_all_frames(f, where)
    except OSError as exc:
        raise DatasetError(f"{where}: damaged data inside the file ({exc})", path) from None
    finally:
        f.close()


def check_dataset(root: str | os.PathLike, *, deep: bool = False) -> DatasetReport:
    """Check every episode file of a dataset directory; never raises for a damaged episode (see the report).

    Raises:
        DatasetError: the directory or its ``meta.json`` is missing or unreadable.
    """
    from .reader import list_episode_files, read_meta

    root = Path(root)
    read_meta(root)
    report = DatasetReport(root=root)
    for _, rel in list_episode_files(root):
        report.checked += 1
        try:
            check_episode_file(root / rel, rel, deep=deep)
        except DatasetError as exc:
            report.problems.append(EpisodeProblem(rel, str(exc).removeprefix(f"{rel}: ")))
    return report


def repair_dataset(root: str | os.PathLike, *, deep: bool = False) -> DatasetReport:
    """Move every damaged episode file to ``root/quarantine/`` and rebuild ``meta.json``'s episode index.

    Runs under the dataset's writer lock, so it is safe beside running writers. Nothing is deleted.
    """
    from .writer import DatasetWriter

    root = Path(root)
    report = check_dataset(root, deep=deep)
    if report.ok:
        return report
    writer = DatasetWriter.__new__(DatasetWriter)
    writer.root = root
    with writer._lock():
        qdir = root / QUARANTINE_DIR
        qdir.mkdir(exist_ok=True)
        for p in report.problems:
            src = root / p.file
            if src.exists():
                os.replace(src, qdir / src.name)
                report.quarantined.append(p.file)
        from .reader import read_meta

        current = read_meta(root)
        writer._reconcile(current)
        writer._write_meta(current)
    return report
