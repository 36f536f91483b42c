"""RAVEN episode datasets on disk: one HDF5 file per episode plus ``meta.json``.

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

Atomicity: an episode is written to a hidden temporary file in ``episodes/``, flushed, fsynced
and renamed to its final name with :func:`os.replace`; ``meta.json`` is replaced the same way.
A writer killed mid-episode leaves at most a hidden temporary file, which readers ignore and the
next :class:`DatasetWriter` on that directory removes. Several processes may append to one
dataset: index allocation and ``meta.json`` updates are serialised by a lock file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import os
import re
import socket
import uuid
import warnings
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from ..atomic import atomic_write_text, commit_temp_file
from ..errors import DatasetError
from .format import (
    CAMERA_MODELS,
    FORMAT_NAME,
    FORMAT_VERSION,
    IMAGE_CONVENTION,
    PIXEL_CENTER,
    ActionStream,
    CameraStream,
    Episode,
    RobotStream,
    check_step,
    validate_metadata,
)

try:  # POSIX advisory locks; on other systems a single writer process is assumed
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "DatasetMeta",
    "DatasetWriter",
    "EpisodeDataset",
    "EpisodeRecorder",
    "MissingCameraParametersError",
    "DatasetFormatError",
    "read_episode",
    "write_episode",
]

META_FILE = "meta.json"
EPISODE_DIR = "episodes"
EPISODE_PATTERN = re.compile(r"^episode_(\d{6,})\.h5$")
ROBOT_FIELDS = ("eef_pos", "eef_quat_wxyz", "gripper")
ACTION_FIELDS = ("target_pos", "target_quat_wxyz", "gripper")
CAMERA_PARAM_FIELDS = ("intrinsics", "extrinsics")
_TMP_PREFIX = ".tmp-"
#: episode metadata field naming what an episode is (``"seed:12"``, ``"demo:<file>:demo_3"``): a dataset holds
#: at most one episode per key, whatever the number of writers
EPISODE_KEY = "episode_key"
CLAIM_DIR = ".claims"


class DatasetFormatError(DatasetError):
    """A file or directory is not a (readable) RAVEN episode dataset."""


class MissingCameraParametersError(DatasetFormatError):
    """A camera stream has images but lacks its intrinsics or extrinsics."""


def _h5py():
    try:
        import h5py
    except ImportError as exc:  # pragma: no cover - h5py is a dependency of the raven extra
        raise ImportError("raven.data needs h5py: pip install 'geotok[raven]'") from exc
    return h5py


# --------------------------------------------------------------------------------------
# atomic file helpers
# --------------------------------------------------------------------------------------


def _temp_name(final: Path) -> Path:
    """A temporary name beside ``final`` that names this host and process (see ``_remove_stale_temp_files``)."""
    return final.parent / f"{_TMP_PREFIX}{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:8]}-{final.name}"


# --------------------------------------------------------------------------------------
# writing one episode file
# --------------------------------------------------------------------------------------


class _EpisodeFileWriter:
    """Streams an episode into a hidden temporary HDF5 file; :meth:`commit` renames it into place.

    RGB frames go to disk as they arrive (resizable datasets, one frame per chunk); the low-dimensional
    streams and camera parameters stay in memory (a few hundred bytes per step) and are written at commit.
    """

    def __init__(self, directory: Path, compression: str | None = "gzip", compression_level: int | None = 4) -> None:
        if compression not in ("gzip", "lzf", None):
            raise ValueError(f"compression: expected 'gzip', 'lzf' or None, got {compression!r}")
        self.compression = compression
        self.compression_opts = compression_level if compression == "gzip" else None
        self.tmp_path = _temp_name(directory / "episode.h5")
        self._file = _h5py().File(self.tmp_path, "w")
        self._lowdim: dict[str, list[np.ndarray]] = {}
        self._models: dict[str, str] = {}
        self._cameras: list[str] | None = None
        self._robots: list[str] | None = None
        self.num_steps = 0
        self.closed = False

    # -- appending ---------------------------------------------------------------------
    def append(self, episode: Episode) -> None:
        """Append every step of a (validated) episode; metadata is set at :meth:`commit`."""
        if self.closed:
            raise RuntimeError("episode writer: already committed or aborted")
        if self._cameras is None:
            self._cameras, self._robots = list(episode.cameras), list(episode.robots)
            self._models = episode.camera_models
        else:
            if set(episode.cameras) != set(self._cameras) or episode.camera_models != self._models:
                raise ValueError(f"episode.cameras: expected cameras/models {self._models}, got {episode.camera_models}")
            if set(episode.robots) != set(self._robots or ()):
                raise ValueError(f"episode.robots: expected robots {self._robots}, got {sorted(episode.robots)}")
        n = episode.num_steps
        for name, cam in episode.cameras.items():
            key = f"cameras/{name}/rgb"
            if key not in self._file:
                H, W = cam.image_size
                grp = self._file.require_group(f"cameras/{name}")
                grp.create_dataset(
                    "rgb",
                    shape=(0, H, W, 3),
                    maxshape=(None, H, W, 3),
                    dtype=np.uint8,
                    chunks=(1, H, W, 3),
                    compression=self.compression,
                    compression_opts=self.compression_opts,
                    shuffle=False,
                )
            ds = self._file[key]
            if ds.shape[1:] != cam.rgb.shape[1:]:
                raise ValueError(f"cameras[{name!r}].rgb: expected frames of shape {ds.shape[1:]}, got {cam.rgb.shape[1:]}")
            ds.resize(self.num_steps + n, axis=0)
            ds[self.num_steps :] = cam.rgb
            for f in ("intrinsics", "extrinsics", "distortion"):
                self._lowdim.setdefault(f"cameras/{name}/{f}", []).append(getattr(cam, f))
        for name, rob in episode.robots.items():
            for f in ROBOT_FIELDS:
                arr = getattr(rob, f)
                prev = self._lowdim.get(f"robots/{name}/{f}")
                if prev and prev[0].shape[1:] != arr.shape[1:]:
                    raise ValueError(f"robots[{name!r}].{f}: expected shape (*, {prev[0].shape[1]}), got {arr.shape}")
                self._lowdim.setdefault(f"robots/{name}/{f}", []).append(arr)
        for name, act in episode.actions.items():
            for f in ACTION_FIELDS:
                self._lowdim.setdefault(f"actions/{name}/{f}", []).append(getattr(act, f))
        self.num_steps += n

    def add_step(self, obs: Mapping[str, Any], action: Mapping[str, Any]) -> None:
        """Append one step given as the RAVEN observation / action dicts (validated)."""
        check_step(obs, action)
        cameras = {}
        for name, cam in obs["cameras"].items():
            dist = cam.get("distortion")
            cameras[name] = CameraStream(
                rgb=np.asarray(cam["rgb"])[None],
                intrinsics=np.asarray(cam["intrinsics"], dtype=np.float64)[None],
                extrinsics=np.asarray(cam["extrinsics"], dtype=np.float64)[None],
                model=cam.get("model", "pinhole"),
                distortion=None if dist is None else np.asarray(dist, dtype=np.float64)[None],
            )
        robots = {
            name: RobotStream(
                eef_pos=np.asarray(r["eef_pos"], dtype=np.float64)[None],
                eef_quat_wxyz=np.asarray(r["eef_quat_wxyz"], dtype=np.float64)[None],
                gripper=np.atleast_1d(np.asarray(r["gripper"], dtype=np.float64))[None],
            )
            for name, r in obs["robots"].items()
        }
        actions = {
            name: ActionStream(
                target_pos=np.asarray(a["target_pos"], dtype=np.float64)[None],
                target_quat_wxyz=np.asarray(a["target_quat_wxyz"], dtype=np.float64)[None],
                gripper=np.atleast_1d(np.asarray(a["gripper"], dtype=np.float64))[None],
            )
            for name, a in action.items()
        }
        self.append(Episode(cameras=cameras, robots=robots, actions=actions))

    # -- finishing ---------------------------------------------------------------------
    def commit(self, final_path: Path, metadata: Mapping[str, Any] | None = None) -> Path:
        """Write metadata and low-dim streams, fsync, and rename the file to ``final_path``."""
        if self.closed:
            raise RuntimeError("episode writer: already committed or aborted")
        try:
            if self.num_steps == 0:
                raise ValueError("episode: expected at least one step before committing, got none")
            meta = validate_metadata("episode.metadata", metadata)
            f = self._file
            for key, parts in self._lowdim.items():
                f.create_dataset(key, data=np.concatenate(parts, axis=0))
            for name, model in self._models.items():
                grp = f[f"cameras/{name}"]
                grp.attrs["model"] = model
                grp.attrs["image_convention"] = IMAGE_CONVENTION
                grp.attrs["pixel_center"] = PIXEL_CENTER
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["num_steps"] = self.num_steps
            f.attrs["metadata"] = json.dumps(meta, allow_nan=False)
            f.flush()
            f.close()
            commit_temp_file(self.tmp_path, final_path)
        except BaseException:
            self.abort()
            raise
        self.closed = True
        return final_path

    def abort(self) -> None:
        """Close and delete the temporary file (idempotent)."""
        self.closed = True
        with contextlib.suppress(Exception):
            self._file.close()
        with contextlib.suppress(OSError):
            self.tmp_path.unlink()

    def __del__(self) -> None:  # an episode neither committed nor discarded is dropped
        if not getattr(self, "closed", True):
            with contextlib.suppress(Exception):
                self.abort()


def write_episode(
    path: str | os.PathLike,
    episode: Episode,
    *,
    compression: str | None = "gzip",
    compression_level: int | None = 4,
) -> Path:
    """Write one episode to ``path`` atomically (temporary file in the same directory, fsync, ``os.replace``).

    Args:
        path: destination ``.h5`` file; its directory must exist.
        episode: a validated :class:`~raven.data.format.Episode`.
        compression: ``"gzip"`` (default, level ``compression_level``), ``"lzf"`` (faster, larger) or ``None``.
    """
    if not isinstance(episode, Episode):
        raise TypeError(f"episode: expected an Episode, got {type(episode).__name__}")
    path = Path(path)
    if not path.parent.is_dir():
        raise ValueError(f"path: directory {str(path.parent)!r} does not exist")
    writer = _EpisodeFileWriter(path.parent, compression, compression_level)
    try:
        writer.append(episode)
    except BaseException:
        writer.abort()
        raise
    return writer.commit(path, episode.metadata)


# --------------------------------------------------------------------------------------
# reading one episode file
# --------------------------------------------------------------------------------------


def _check_episode_file(f: Any, where: str) -> None:
    """Structural check of an open episode file; raises DatasetFormatError naming what is missing."""
    if f.attrs.get("format") != FORMAT_NAME:
        raise DatasetFormatError(f"{where}: not a RAVEN episode file (attribute format={f.attrs.get('format')!r}, expected {FORMAT_NAME!r})")
    version = int(f.attrs.get("format_version", -1))
    if version > FORMAT_VERSION or version < 1:
        raise DatasetFormatError(f"{where}: format_version {version} is not supported (this reader knows 1..{FORMAT_VERSION})")
    if "cameras" not in f or len(f["cameras"]) == 0:
        raise MissingCameraParametersError(f"{where}: no cameras group (RAVEN needs RGB with per-step intrinsics and extrinsics)")
    for name, grp in f["cameras"].items():
        missing = [k for k in ("rgb",) + CAMERA_PARAM_FIELDS if k not in grp]
        if "model" not in grp.attrs:
            missing.append("model attribute")
        if missing:
            raise MissingCameraParametersError(
                f"{where}: camera {name!r} lacks {', '.join(missing)}: RAVEN needs per-step camera parameters "
                "(intrinsics [T, 3, 3] and camera-to-world extrinsics [T, 4, 4]); for robomimic/MimicGen files "
                "re-render them with examples/raven/import_robomimic.py"
            )
        if grp.attrs["model"] not in CAMERA_MODELS:
            raise DatasetFormatError(f"{where}: camera {name!r} has model {grp.attrs['model']!r}, expected one of {CAMERA_MODELS}")
        conv = grp.attrs.get("image_convention", IMAGE_CONVENTION)
        if conv != IMAGE_CONVENTION:
            raise DatasetFormatError(f"{where}: camera {name!r} has image_convention {conv!r}, expected {IMAGE_CONVENTION!r}")
        pc = grp.attrs.get("pixel_center", PIXEL_CENTER)
        if pc != PIXEL_CENTER:
            raise DatasetFormatError(f"{where}: camera {name!r} has pixel_center {pc!r}, expected {PIXEL_CENTER!r}")
    for group, fields in (("robots", ROBOT_FIELDS), ("actions", ACTION_FIELDS)):
        if group not in f or len(f[group]) == 0:
            raise DatasetFormatError(f"{where}: no {group!r} group")
        for name, grp in f[group].items():
            missing = [k for k in fields if k not in grp]
            if missing:
                raise DatasetFormatError(f"{where}: {group}/{name} lacks {', '.join(missing)}")


def _load_episode_from_file(f: Any, where: str) -> Episode:
    _check_episode_file(f, where)
    cameras = {}
    for name, grp in f["cameras"].items():
        cameras[name] = CameraStream(
            rgb=grp["rgb"][()],
            intrinsics=grp["intrinsics"][()],
            extrinsics=grp["extrinsics"][()],
            model=str(grp.attrs["model"]),
            distortion=grp["distortion"][()] if "distortion" in grp else None,
        )
    robots = {n: RobotStream(**{k: g[k][()] for k in ROBOT_FIELDS}) for n, g in f["robots"].items()}
    actions = {n: ActionStream(**{k: g[k][()] for k in ACTION_FIELDS}) for n, g in f["actions"].items()}
    return Episode(cameras=cameras, robots=robots, actions=actions, metadata=json.loads(f.attrs.get("metadata", "{}")))


def read_episode(path: str | os.PathLike) -> Episode:
    """Load a whole episode file into memory (validated like on write)."""
    path = Path(path)
    with _h5py().File(path, "r") as f:
        return _load_episode_from_file(f, path.name)


# --------------------------------------------------------------------------------------
# dataset metadata
# --------------------------------------------------------------------------------------


@dataclasses.dataclass
class DatasetMeta:
    """What ``meta.json`` declares about a dataset (the episode index is maintained by the writer).

    Attributes:
        task: task name (``"Lift"``, ``"ur5_pick_cube"``, ...).
        control_freq: control frequency in Hz.
        camera_models: camera name -> model; ``None`` = taken from the first episode.
        robot_names: arm names; ``None`` = taken from the first episode.
        metadata: free-form JSON object (env_args, collection settings, calibration notes, ...).
    """

    task: str | None = None
    control_freq: float | None = None
    camera_models: dict[str, str] | None = None
    robot_names: list[str] | None = None
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.task is not None and not isinstance(self.task, str):
            raise TypeError(f"meta.task: expected a string or None, got {type(self.task).__name__}")
        if self.control_freq is not None:
            cf = float(self.control_freq)
            if not np.isfinite(cf) or cf <= 0:
                raise ValueError(f"meta.control_freq: expected a positive number of Hz, got {self.control_freq!r}")
            self.control_freq = cf
        if self.camera_models is not None:
            if not isinstance(self.camera_models, Mapping):
                raise TypeError("meta.camera_models: expected a dict camera name -> model")
            for name, model in self.camera_models.items():
                if model not in CAMERA_MODELS:
                    raise ValueError(f"meta.camera_models[{name!r}]: expected one of {CAMERA_MODELS}, got {model!r}")
            self.camera_models = dict(self.camera_models)
        if self.robot_names is not None:
            self.robot_names = [str(r) for r in self.robot_names]
        self.metadata = validate_metadata("meta.metadata", self.metadata)


def _read_meta(root: Path) -> dict[str, Any]:
    if root.is_file():
        _reject_single_file(root)
    path = root / META_FILE
    if not root.exists():
        raise DatasetFormatError(f"dataset: the directory {str(root)!r} does not exist (check the path)", root)
    if not path.is_file():
        raise DatasetFormatError(f"{str(root)!r} is not a RAVEN dataset: {META_FILE} is missing", root)
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetFormatError(f"{path}: not valid JSON text ({exc}); restore it or rebuild it with "
                                 f"`python examples/raven/check_dataset.py {root} --repair`", path) from None
    if not isinstance(meta, dict):
        raise DatasetFormatError(f"{path}: expected a JSON object, got {type(meta).__name__}", path)
    if meta.get("format") != FORMAT_NAME:
        raise DatasetFormatError(f"{path}: format is {meta.get('format')!r}, expected {FORMAT_NAME!r}")
    if int(meta.get("version", -1)) > FORMAT_VERSION:
        raise DatasetFormatError(f"{path}: version {meta.get('version')} is newer than this reader ({FORMAT_VERSION})")
    return meta


def _reject_single_file(path: Path) -> None:
    """A file was given where a dataset directory is expected: say what it is and what to do."""
    hint = f"{str(path)!r} is a file; a RAVEN dataset is a directory with {META_FILE} and {EPISODE_DIR}/"
    try:
        with _h5py().File(path, "r") as f:
            robomimic = "data" in f and any(k.startswith("demo") for k in f["data"].keys())
            episode = f.attrs.get("format") == FORMAT_NAME
    except Exception:  # not HDF5
        raise DatasetFormatError(hint) from None
    if robomimic:
        raise MissingCameraParametersError(
            f"{hint}. It looks like a robomimic / MimicGen file, which stores no camera parameters: convert it "
            "with examples/raven/import_robomimic.py (it re-renders the cameras with their intrinsics and extrinsics)"
        )
    if episode:
        raise DatasetFormatError(f"{hint}. It is a single RAVEN episode file: open its dataset directory, or use read_episode")
    raise DatasetFormatError(hint)


def _list_episode_files(root: Path) -> list[tuple[int, str]]:
    d = root / EPISODE_DIR
    if not d.is_dir():
        return []
    out = []
    for entry in os.listdir(d):
        m = EPISODE_PATTERN.match(entry)
        if m:
            out.append((int(m.group(1)), f"{EPISODE_DIR}/{entry}"))
    return sorted(out)


def _episode_summary(f: Any) -> dict[str, Any]:
    meta = json.loads(f.attrs.get("metadata", "{}"))
    return {
        "num_steps": int(f.attrs["num_steps"]),
        "cameras": {n: {"model": str(g.attrs["model"]), "height": int(g["rgb"].shape[1]), "width": int(g["rgb"].shape[2])} for n, g in f["cameras"].items()},
        "robots": {n: {"gripper_dim": int(g["gripper"].shape[1])} for n, g in f["robots"].items()},
        "success": meta.get("success"),
        "key": meta.get(EPISODE_KEY),
    }


# --------------------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------------------


class EpisodeRecorder:
    """Streams one episode to disk step by step; returned by :meth:`DatasetWriter.record_episode`.

    Used as a context manager: a clean exit commits the episode (atomically, with the next free
    index), an exception discards it, a crash leaves only a hidden temporary file. ``metadata`` can
    be updated until the end (for example ``rec.metadata["success"] = True``).
    """

    def __init__(self, writer: "DatasetWriter", metadata: Mapping[str, Any] | None) -> None:
        self._writer = writer
        self.metadata: dict[str, Any] = dict(metadata or {})
        self._file = _EpisodeFileWriter(writer.root / EPISODE_DIR, writer.compression, writer.compression_level)
        self._reference: tuple[Mapping[str, Any], Mapping[str, Any]] | None = None
        self.index: int | None = None
        self._discarded = False

    @property
    def num_steps(self) -> int:
        return self._file.num_steps

    def add_step(self, obs: Mapping[str, Any], action: Mapping[str, Any]) -> None:
        """Append one step: the observation dict at ``t`` and the action issued after it."""
        check_step(obs, action, reference=self._reference)
        if self._reference is None:
            self._reference = (obs, action)
        self._file.add_step(obs, action)

    def add_steps(self, episode: Episode) -> None:
        """Append a block of steps given as an :class:`Episode` (its metadata is ignored)."""
        self._file.append(episode)

    def discard(self) -> None:
        """Drop the episode (for example an unsuccessful demonstration)."""
        self._discarded = True
        self._file.abort()

    def commit(self) -> int | None:
        """Commit now; returns the episode index (``None`` if discarded)."""
        if self._discarded:
            return None
        if self.index is None:
            self.index = self._writer._commit(self._file, self.metadata)
        return self.index

    def __enter__(self) -> "EpisodeRecorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.discard()
        else:
            self.commit()


class DatasetWriter:
    """Appends episodes to a dataset directory (created if needed).

    Args:
        root: dataset directory.
        meta: :class:`DatasetMeta` or a dict of its fields. For an existing dataset, given fields must agree
            with ``meta.json`` (``metadata`` entries are merged in).
        compression: ``"gzip"`` (default), ``"lzf"`` or ``None`` for the RGB frames.
        compression_level: gzip level 0..9.

    Episodes are checked against the dataset: same camera names and models, same image sizes, same robots
    and gripper dimensions. Several processes may write to one directory at the same time.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        meta: DatasetMeta | Mapping[str, Any] | None = None,
        *,
        compression: str | None = "gzip",
        compression_level: int | None = 4,
    ) -> None:
        if compression not in ("gzip", "lzf", None):
            raise ValueError(f"compression: expected 'gzip', 'lzf' or None, got {compression!r}")
        if meta is None:
            meta = DatasetMeta()
        elif isinstance(meta, Mapping):
            unknown = set(meta) - {f.name for f in dataclasses.fields(DatasetMeta)}
            if unknown:
                raise ValueError(f"meta: unknown fields {sorted(unknown)}; expected those of DatasetMeta")
            meta = DatasetMeta(**meta)
        elif not isinstance(meta, DatasetMeta):
            raise TypeError(f"meta: expected a DatasetMeta or dict, got {type(meta).__name__}")
        self.root = Path(root)
        self.compression = compression
        self.compression_level = compression_level
        (self.root / EPISODE_DIR).mkdir(parents=True, exist_ok=True)
        with self._lock():
            self._remove_stale_temp_files()
            if (self.root / META_FILE).exists():
                current = _read_meta(self.root)
                self._merge_meta(current, meta)
            else:
                current = {
                    "format": FORMAT_NAME,
                    "version": FORMAT_VERSION,
                    "task": meta.task,
                    "control_freq": meta.control_freq,
                    "cameras": {n: {"model": m} for n, m in (meta.camera_models or {}).items()},
                    "robots": {n: {} for n in (meta.robot_names or [])},
                    "metadata": meta.metadata,
                    "num_episodes": 0,
                    "num_steps": 0,
                    "episodes": [],
                }
            self._reconcile(current)
            self._write_meta(current)

    # -- public API --------------------------------------------------------------------
    @property
    def meta(self) -> dict[str, Any]:
        """The current ``meta.json`` content (re-read from disk)."""
        return _read_meta(self.root)

    def __len__(self) -> int:
        return len(_list_episode_files(self.root))

    def add_episode(self, episode: Episode) -> int:
        """Write ``episode`` atomically; returns its index, or ``None`` when the dataset already holds an episode
        with its ``episode_key`` (:data:`EPISODE_KEY`): nothing is written then."""
        if not isinstance(episode, Episode):
            raise TypeError(f"episode: expected an Episode, got {type(episode).__name__}")
        writer = _EpisodeFileWriter(self.root / EPISODE_DIR, self.compression, self.compression_level)
        try:
            writer.append(episode)
        except BaseException:
            writer.abort()
            raise
        return self._commit(writer, episode.metadata)

    def record_episode(self, metadata: Mapping[str, Any] | None = None) -> EpisodeRecorder:
        """Start streaming a new episode; use as ``with writer.record_episode() as rec: rec.add_step(obs, act)``."""
        return EpisodeRecorder(self, metadata)

    def episode_keys(self) -> set[str]:
        """The ``episode_key`` metadata values of the episodes in the dataset (see :data:`EPISODE_KEY`)."""
        with self._lock():
            current = _read_meta(self.root)
            self._reconcile(current)
            return self._keys(current)

    @staticmethod
    def _keys(current: Mapping[str, Any]) -> set[str]:
        return {e["key"] for e in current.get("episodes", []) if e.get("key") is not None}

    def claim(self, key: str) -> bool:
        """Claim ``key`` for this process before producing its episode: ``False`` when the dataset already holds it
        or a live process (of this host) claimed it. Claims of dead processes are broken; :meth:`release` ends one.
        A claim saves duplicate work; the commit-time check of :data:`EPISODE_KEY` makes duplicates impossible.
        """
        claim_dir = self.root / CLAIM_DIR
        claim_dir.mkdir(exist_ok=True)
        path = claim_dir / _claim_name(key)
        with self._lock():
            current = _read_meta(self.root)
            self._reconcile(current)
            if key in self._keys(current):
                return False
            if path.exists():
                try:
                    host, pid = path.read_text().split(":")
                    if host != socket.gethostname() or _pid_alive(int(pid)):
                        return False
                except (OSError, ValueError):
                    pass
            path.write_text(f"{socket.gethostname()}:{os.getpid()}")
        return True

    def release(self, key: str) -> None:
        """End this process's claim of ``key`` (after its episode was committed or dropped)."""
        with contextlib.suppress(OSError):
            (self.root / CLAIM_DIR / _claim_name(key)).unlink()

    # -- internals ---------------------------------------------------------------------
    @contextlib.contextmanager
    def _lock(self) -> Iterator[None]:
        if fcntl is None:  # pragma: no cover
            yield
            return
        with open(self.root / ".lock", "a+") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

    def _remove_stale_temp_files(self) -> None:
        """Delete temporary files left by writer processes of this host that no longer run."""
        host = socket.gethostname()
        for d in (self.root, self.root / EPISODE_DIR):
            for entry in os.listdir(d):
                if not entry.startswith(_TMP_PREFIX + host + "-"):
                    continue
                try:
                    pid = int(entry[len(_TMP_PREFIX + host + "-") :].split("-", 1)[0])
                except ValueError:
                    continue
                if not _pid_alive(pid):
                    with contextlib.suppress(OSError):
                        (d / entry).unlink()

    def _merge_meta(self, current: dict[str, Any], meta: DatasetMeta) -> None:
        has_episodes = bool(_list_episode_files(self.root))
        if not has_episodes:  # nothing was written yet: the new declarations replace the old (a failed run's typo)
            for key in ("task", "control_freq"):
                if getattr(meta, key) is not None:
                    current[key] = getattr(meta, key)
            if meta.camera_models:
                current["cameras"] = {n: {"model": m} for n, m in meta.camera_models.items()}
            if meta.robot_names:
                current["robots"] = {n: {} for n in meta.robot_names}
            current["metadata"] = {**current.get("metadata", {}), **meta.metadata}
            return
        for key in ("task", "control_freq"):
            given = getattr(meta, key)
            if given is not None:
                if current.get(key) is not None and current[key] != given:
                    raise ValueError(f"meta.{key}: the dataset at {str(self.root)!r} has {current[key]!r}, got {given!r}")
                current[key] = given
        if meta.camera_models:
            if has_episodes and set(meta.camera_models) != set(current["cameras"]):
                raise ValueError(
                    f"meta.camera_models: the dataset at {str(self.root)!r} has cameras {sorted(current['cameras'])}, "
                    f"got {sorted(meta.camera_models)}"
                )
            for name, model in meta.camera_models.items():
                have = current["cameras"].get(name, {}).get("model")
                if have is not None and have != model:
                    raise ValueError(f"meta.camera_models[{name!r}]: the dataset has {have!r}, got {model!r}")
                current["cameras"].setdefault(name, {})["model"] = model
        if meta.robot_names:
            if has_episodes and set(meta.robot_names) != set(current["robots"]):
                raise ValueError(
                    f"meta.robot_names: the dataset at {str(self.root)!r} has robots {sorted(current['robots'])}, "
                    f"got {sorted(meta.robot_names)}"
                )
            for name in meta.robot_names:
                current["robots"].setdefault(name, {})
        current["metadata"] = {**current.get("metadata", {}), **meta.metadata}

    def _reconcile(self, current: dict[str, Any]) -> None:
        """Make the episode index in ``current`` match the files on disk (after a crash between rename and meta update)."""
        known = {e["file"]: e for e in current.get("episodes", [])}
        episodes = []
        for index, rel in _list_episode_files(self.root):
            entry = known.get(rel)
            if entry is None:
                try:
                    with _h5py().File(self.root / rel, "r") as f:
                        _check_episode_file(f, rel)
                        summary = _episode_summary(f)
                except (OSError, KeyError, DatasetError) as exc:  # a damaged file blocks no writer: left out, named
                    warnings.warn(f"{rel}: damaged episode file left out of meta.json ({exc}); "
                                  f"`check_dataset.py {self.root} --repair` moves it to quarantine/", stacklevel=3)
                    continue
                self._check_against(current, summary, rel)
                entry = {"index": index, "file": rel, "num_steps": summary["num_steps"], "success": summary["success"],
                         "key": summary.get("key")}
            episodes.append(entry)
        current["episodes"] = episodes
        current["num_episodes"] = len(episodes)
        current["num_steps"] = int(sum(e["num_steps"] for e in episodes))

    def _check_against(self, current: dict[str, Any], summary: dict[str, Any], where: str) -> None:
        cams, robs = current["cameras"], current["robots"]
        if cams and set(summary["cameras"]) != set(cams):
            raise ValueError(f"{where}: expected cameras {sorted(cams)}, got {sorted(summary['cameras'])}")
        for name, info in summary["cameras"].items():
            have = cams.setdefault(name, {})
            for key in ("model", "height", "width"):
                if have.get(key) is not None and have[key] != info[key]:
                    raise ValueError(f"{where}: camera {name!r} has {key} {info[key]!r}, the dataset has {have[key]!r}")
                have[key] = info[key]
        if robs and set(summary["robots"]) != set(robs):
            raise ValueError(f"{where}: expected robots {sorted(robs)}, got {sorted(summary['robots'])}")
        for name, info in summary["robots"].items():
            have = robs.setdefault(name, {})
            if have.get("gripper_dim") is not None and have["gripper_dim"] != info["gripper_dim"]:
                raise ValueError(f"{where}: robot {name!r} has gripper_dim {info['gripper_dim']}, the dataset has {have['gripper_dim']}")
            have["gripper_dim"] = info["gripper_dim"]

    def _write_meta(self, current: dict[str, Any]) -> None:
        meta_path = self.root / META_FILE
        atomic_write_text(meta_path, json.dumps(current, indent=2, allow_nan=False) + "\n", temp_path=_temp_name(meta_path))

    def _summary_of_pending(self, writer: _EpisodeFileWriter, metadata: Mapping[str, Any] | None) -> dict[str, Any]:
        f = writer._file
        return {
            "num_steps": writer.num_steps,
            "cameras": {
                n: {"model": writer._models[n], "height": int(f[f"cameras/{n}/rgb"].shape[1]), "width": int(f[f"cameras/{n}/rgb"].shape[2])}
                for n in writer._models
            },
            "robots": {n: {"gripper_dim": int(writer._lowdim[f"robots/{n}/gripper"][0].shape[1])} for n in (writer._robots or [])},
            "success": (metadata or {}).get("success"),
            "key": (metadata or {}).get(EPISODE_KEY),
        }

    def _commit(self, writer: _EpisodeFileWriter, metadata: Mapping[str, Any] | None) -> int | None:
        if writer.num_steps == 0:
            writer.abort()
            raise ValueError("episode: expected at least one step, got none (nothing was written)")
        try:
            metadata = validate_metadata("episode.metadata", metadata)
        except BaseException:
            writer.abort()
            raise
        with self._lock():
            current = _read_meta(self.root)
            self._reconcile(current)
            summary = self._summary_of_pending(writer, metadata)
            if summary["key"] is not None and summary["key"] in self._keys(current):
                writer.abort()  # another writer got there first: the dataset keeps one episode per key
                return None
            try:
                self._check_against(current, summary, "episode")
            except BaseException:
                writer.abort()
                raise
            files = _list_episode_files(self.root)
            index = files[-1][0] + 1 if files else 0
            rel = f"{EPISODE_DIR}/episode_{index:06d}.h5"
            writer.commit(self.root / rel, metadata)
            current["episodes"].append({"index": index, "file": rel, "num_steps": summary["num_steps"],
                                        "success": summary["success"], "key": summary["key"]})
            current["num_episodes"] = len(current["episodes"])
            current["num_steps"] = int(sum(e["num_steps"] for e in current["episodes"]))
            self._write_meta(current)
        return index


def _claim_name(key: str) -> str:
    import hashlib

    return hashlib.sha1(key.encode()).hexdigest()[:20]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError as exc:
        return exc.errno == errno.EPERM
    return True


# --------------------------------------------------------------------------------------
# reader
# --------------------------------------------------------------------------------------


class EpisodeDataset:
    """Read access to a dataset directory; HDF5 files are opened lazily, once per process.

    Args:
        root: dataset directory (with ``meta.json``).
        check: open every episode file now and check its structure (in particular that every camera has
            intrinsics and extrinsics: :class:`MissingCameraParametersError` otherwise) and its values
            (shapes, finite, unit quaternions, rigid extrinsics: :func:`raven.data.check.check_episode_values`).
            With ``False`` the checks happen when an episode is first opened.
        skip_damaged: leave out (with a warning) the episode files that cannot be read or fail the checks,
            instead of raising a :class:`~raven.errors.DatasetError` naming the first one; they are listed in
            :attr:`damaged`. Needs ``check=True``.

    The object can be pickled (for ``DataLoader`` workers): open handles are not pickled, each process
    opens its own.
    """

    def __init__(self, root: str | os.PathLike, *, check: bool = True, skip_damaged: bool = False) -> None:
        self.root = Path(root)
        self._meta = _read_meta(self.root)
        files = _list_episode_files(self.root)
        #: ``(file, reason)`` of the episode files left out by ``skip_damaged``
        self.damaged: list[tuple[str, str]] = []
        if skip_damaged:
            if not check:
                raise ValueError("skip_damaged: needs check=True")
            from .check import check_episode_file

            kept = []
            for index, rel in files:
                try:
                    check_episode_file(self.root / rel, rel)
                except DatasetError as exc:
                    self.damaged.append((rel, str(exc)))
                    warnings.warn(f"skipping a damaged episode: {exc}", stacklevel=2)
                else:
                    kept.append((index, rel))
            files = kept
        known = {e["file"]: e for e in self._meta.get("episodes", [])}
        self._files = [rel for _, rel in files]
        self._indices = [i for i, _ in files]
        self._lengths: list[int | None] = [known[rel]["num_steps"] if rel in known else None for rel in self._files]
        self._handles: dict[int, Any] = {}
        self._rgb: dict[tuple[int, str], Any] = {}  # cached h5py Datasets (a group lookup costs as much as a read)
        self._pid = os.getpid()
        self._checked: set[int] = set()
        cams = self._meta.get("cameras") or {}
        if not cams and self._files:  # meta.json written before any episode: take the first episode's cameras
            from .check import open_episode_file

            with open_episode_file(self.root / self._files[0], self._files[0]) as f:
                _check_episode_file(f, self._files[0])
                cams = _episode_summary(f)["cameras"]
        if self._files and not cams:
            raise MissingCameraParametersError(f"{str(self.root)!r}: meta.json declares no cameras")
        self._camera_models = {n: c.get("model", "pinhole") for n, c in cams.items()}
        self._robot_names = list((self._meta.get("robots") or {}).keys())
        if check:
            for i in range(len(self._files)):
                self.file(i)
            self.close()

    # -- handles -----------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_handles"] = {}
        state["_rgb"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._pid = os.getpid()

    def file(self, i: int) -> Any:
        """The open ``h5py.File`` of episode ``i`` (opened on first use in this process, checked once)."""
        if os.getpid() != self._pid:  # forked: never reuse the parent's handles
            self._handles = {}
            self._rgb = {}
            self._pid = os.getpid()
        i = self._check_index(i)
        f = self._handles.get(i)
        if f is None:
            from .check import check_episode_values, open_episode_file

            f = open_episode_file(self.root / self._files[i], self._files[i])
            if i not in self._checked:
                try:
                    try:
                        _check_episode_file(f, self._files[i])
                        self._check_consistent(f, self._files[i])
                        check_episode_values(f, self._files[i])
                    except (OSError, KeyError) as exc:
                        raise DatasetError(f"{self._files[i]}: damaged episode file ({exc!r})", self.root / self._files[i]) from None
                except BaseException:
                    f.close()
                    raise
                self._checked.add(i)
                if self._lengths[i] is None:
                    self._lengths[i] = int(f.attrs["num_steps"])
            self._handles[i] = f
        return f

    def close(self) -> None:
        """Close every handle this process opened."""
        if os.getpid() == self._pid:
            for f in self._handles.values():
                with contextlib.suppress(Exception):
                    f.close()
        self._handles = {}
        self._rgb = {}

    def __enter__(self) -> "EpisodeDataset":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order
        with contextlib.suppress(Exception):
            self.close()

    def _check_index(self, i: int) -> int:
        n = len(self._files)
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"episode index: expected an int, got {type(i).__name__}")
        if not -n <= i < n:
            raise IndexError(f"episode index: expected -{n} <= i < {n}, got {i}")
        return int(i) % n

    def _check_consistent(self, f: Any, where: str) -> None:
        cams = set(f["cameras"].keys())
        if cams != set(self._camera_models):
            raise DatasetFormatError(f"{where}: cameras {sorted(cams)} differ from the dataset's {sorted(self._camera_models)}")
        for n in cams:
            if f["cameras"][n].attrs["model"] != self._camera_models[n]:
                raise DatasetFormatError(f"{where}: camera {n!r} has model {f['cameras'][n].attrs['model']!r}, the dataset declares {self._camera_models[n]!r}")

    # -- properties --------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._files)

    @property
    def meta(self) -> dict[str, Any]:
        """The content of ``meta.json`` as read at construction."""
        return json.loads(json.dumps(self._meta))

    @property
    def task(self) -> str | None:
        return self._meta.get("task")

    @property
    def control_freq(self) -> float | None:
        return self._meta.get("control_freq")

    @property
    def camera_names(self) -> list[str]:
        return list(self._camera_models)

    @property
    def camera_models(self) -> dict[str, str]:
        """Camera name -> model (``"pinhole"``, ``"fisheye"`` or ``"equidistant"``)."""
        return dict(self._camera_models)

    @property
    def robot_names(self) -> list[str]:
        if not self._robot_names and self._files:
            self._robot_names = list(self.file(0)["robots"].keys())
        return list(self._robot_names)

    @property
    def image_sizes(self) -> dict[str, tuple[int, int]]:
        """Camera name -> ``(H, W)`` as stored."""
        if not self._files:
            return {n: (c["height"], c["width"]) for n, c in self._meta.get("cameras", {}).items() if "height" in c}
        return {n: tuple(int(s) for s in self.file(0)[f"cameras/{n}/rgb"].shape[1:3]) for n in self.camera_names}

    @property
    def gripper_dims(self) -> dict[str, int]:
        """Robot name -> number of gripper state values ``G``."""
        return {n: int(self.file(0)[f"robots/{n}/gripper"].shape[1]) for n in self.robot_names} if self._files else {}

    @property
    def episode_files(self) -> list[Path]:
        return [self.root / rel for rel in self._files]

    @property
    def episode_indices(self) -> list[int]:
        """The on-disk indices (``episode_XXXXXX``) of the episodes, in order."""
        return list(self._indices)

    def num_steps(self, i: int) -> int:
        """Number of steps ``T`` of episode ``i``."""
        i = self._check_index(i)
        if self._lengths[i] is None:
            self.file(i)
        return int(self._lengths[i])  # type: ignore[arg-type]

    @property
    def episode_lengths(self) -> np.ndarray:
        """``int64[num_episodes]`` steps per episode."""
        return np.array([self.num_steps(i) for i in range(len(self))], dtype=np.int64)

    # -- reading -----------------------------------------------------------------------
    def episode_metadata(self, i: int) -> dict[str, Any]:
        """The JSON metadata of episode ``i`` (task, seed, success, ...)."""
        return json.loads(self.file(i).attrs.get("metadata", "{}"))

    def load_episode(self, i: int) -> Episode:
        """Load episode ``i`` fully into memory as an :class:`Episode`."""
        return _load_episode_from_file(self.file(i), self._files[self._check_index(i)])

    def __getitem__(self, i: int) -> Episode:
        return self.load_episode(i)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.load_episode(i)

    def read_rgb(self, i: int, camera: str, index: slice | Sequence[int] | np.ndarray = slice(None)) -> np.ndarray:
        """``uint8[n, H, W, 3]`` frames of one camera; ``index`` is a slice or any integer indices (repeats allowed)."""
        f = self.file(i)  # also resets the caches in a forked process
        key = (self._check_index(i), camera)
        ds = self._rgb.get(key)
        if ds is None:
            if camera not in f["cameras"]:
                raise KeyError(f"camera: {camera!r} is not one of the dataset's cameras {self.camera_names}")
            ds = self._rgb[key] = f["cameras"][camera]["rgb"]
        try:
            return self._read_frames(ds, index)
        except OSError as exc:  # bytes damaged inside the file: name it and the camera
            raise DatasetError(
                f"{self._files[key[0]]}: damaged image data in cameras/{camera}/rgb ({exc}); "
                f"run `python examples/raven/check_dataset.py {self.root} --deep --repair` to quarantine it",
                self.root / self._files[key[0]],
            ) from None

    @staticmethod
    def _read_frames(ds: Any, index: slice | Sequence[int] | np.ndarray) -> np.ndarray:
        if isinstance(index, slice):
            return ds[index]
        idx = np.asarray(index, dtype=np.int64)
        if idx.ndim != 1:
            raise ValueError(f"index: expected a slice or a 1-D sequence of frame indices, got shape {idx.shape}")
        if idx.size == 0:
            return np.zeros((0,) + ds.shape[1:], dtype=np.uint8)
        T = ds.shape[0]
        lo, hi = int(idx.min()), int(idx.max())
        if lo < -T or hi >= T:
            raise IndexError(f"index: frame indices must lie in [-{T}, {T}), got {lo}..{hi}")
        idx = idx % T
        lo, hi = int(idx.min()), int(idx.max())
        block = np.empty((hi + 1 - lo,) + ds.shape[1:], dtype=ds.dtype)
        ds.read_direct(block, np.s_[lo : hi + 1])  # cheaper than ds[lo:hi+1] (no selection object)
        return block if (idx.size == block.shape[0] and np.array_equal(idx, np.arange(lo, hi + 1))) else block[idx - lo]

    def read_camera_params(self, i: int) -> dict[str, dict[str, np.ndarray]]:
        """Camera name -> ``{"intrinsics" [T,3,3], "extrinsics" [T,4,4], "distortion" [T,4]}`` (float64)."""
        f = self.file(i)
        out = {}
        for n in self.camera_names:
            g = f["cameras"][n]
            T = g["rgb"].shape[0]
            out[n] = {
                "intrinsics": g["intrinsics"][()],
                "extrinsics": g["extrinsics"][()],
                "distortion": g["distortion"][()] if "distortion" in g else np.zeros((T, 4)),
            }
        return out

    def read_low_dim(self, i: int) -> dict[str, dict[str, dict[str, np.ndarray]]]:
        """The low-dimensional streams of episode ``i``: ``{"robots": {arm: {...}}, "actions": {arm: {...}}}`` (float64)."""
        f = self.file(i)
        return {
            "robots": {n: {k: g[k][()] for k in ROBOT_FIELDS} for n, g in f["robots"].items()},
            "actions": {n: {k: g[k][()] for k in ACTION_FIELDS} for n, g in f["actions"].items()},
        }

    def iter_low_dim(self, episodes: Sequence[int] | None = None) -> Iterator[tuple[int, dict[str, dict[str, dict[str, np.ndarray]]]]]:
        """Yield ``(i, read_low_dim(i))`` for the given episodes (all by default), without touching images."""
        for i in range(len(self)) if episodes is None else episodes:
            yield int(i), self.read_low_dim(int(i))

    def low_dim_arrays(self, episodes: Sequence[int] | None = None) -> dict[str, dict[str, dict[str, np.ndarray]]]:
        """Every low-dim stream concatenated over episodes along time (for normalization statistics).

        Returns ``{"robots": {arm: {"eef_pos": [N, 3], ...}}, "actions": {arm: {...}}, "episode": int64[N], "t": int64[N]}``
        where ``N`` is the total number of steps; ``episode``/``t`` say where each row came from.
        """
        parts: dict[str, dict[str, dict[str, list[np.ndarray]]]] = {"robots": {}, "actions": {}}
        ep, ts = [], []
        for i, low in self.iter_low_dim(episodes):
            for group in ("robots", "actions"):
                for arm, fields in low[group].items():
                    for k, v in fields.items():
                        parts[group].setdefault(arm, {}).setdefault(k, []).append(v)
            T = next(iter(low["robots"].values()))["eef_pos"].shape[0]
            ep.append(np.full(T, i, dtype=np.int64))
            ts.append(np.arange(T, dtype=np.int64))
        out: dict[str, Any] = {
            g: {arm: {k: np.concatenate(v, axis=0) for k, v in fields.items()} for arm, fields in parts[g].items()} for g in parts
        }
        out["episode"] = np.concatenate(ep) if ep else np.zeros(0, dtype=np.int64)
        out["t"] = np.concatenate(ts) if ts else np.zeros(0, dtype=np.int64)
        return out
