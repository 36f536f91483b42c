"""Writing RAVEN episode datasets: :class:`DatasetWriter` (appends to a dataset directory) and :func:`write_episode`.

The layout written here is :mod:`raven.data.layout`'s; :mod:`raven.data.reader` reads it.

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
import hashlib
import json
import os
import socket
import uuid
import warnings
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from ..atomic import atomic_write_text, commit_temp_file
from ..errors import DatasetError
from .format import (
    FORMAT_NAME,
    FORMAT_VERSION,
    IMAGE_CONVENTION,
    PIXEL_CENTER,
    ActionStream,
    CameraStream,
    Episode,
    RobotStream,
    check_step,
    known_camera_models,
    validate_metadata,
)
from .layout import (
    ACTION_FIELDS,
    CLAIM_DIR,
    EPISODE_DIR,
    EPISODE_KEY,
    META_FILE,
    ROBOT_FIELDS,
    TMP_PREFIX,
    h5py_module,
)
from .reader import check_episode_structure, episode_summary, list_episode_files, read_meta

try:  # POSIX advisory locks; on other systems a single writer process is assumed
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "DatasetMeta",
    "DatasetWriter",
    "EpisodeRecorder",
    "write_episode",
]


# --------------------------------------------------------------------------------------
# temporary files
# --------------------------------------------------------------------------------------


def _temp_name(final: Path) -> Path:
    """A temporary name beside ``final`` that names this host and process (see ``_remove_stale_temp_files``)."""
    return final.parent / f"{TMP_PREFIX}{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:8]}-{final.name}"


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
        self._file = h5py_module().File(self.tmp_path, "w")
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
                if model not in known_camera_models():
                    raise ValueError(f"meta.camera_models[{name!r}]: expected one of {sorted(known_camera_models())}, "
                                     f"got {model!r}")
            self.camera_models = dict(self.camera_models)
        if self.robot_names is not None:
            self.robot_names = [str(r) for r in self.robot_names]
        self.metadata = validate_metadata("meta.metadata", self.metadata)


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
                current = read_meta(self.root)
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
        return read_meta(self.root)

    def __len__(self) -> int:
        return len(list_episode_files(self.root))

    def add_episode(self, episode: Episode) -> int:
        """Write ``episode`` atomically; returns its index, or ``None`` when the dataset already holds an episode
        with its ``episode_key`` (:data:`~raven.data.layout.EPISODE_KEY`): nothing is written then."""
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
        """The ``episode_key`` metadata values of the episodes in the dataset (see :data:`~raven.data.layout.EPISODE_KEY`)."""
        with self._lock():
            current = read_meta(self.root)
            self._reconcile(current)
            return self._keys(current)

    @staticmethod
    def _keys(current: Mapping[str, Any]) -> set[str]:
        return {e["key"] for e in current.get("episodes", []) if e.get("key") is not None}

    def claim(self, key: str) -> bool:
        """Claim ``key`` for this process before producing its episode: ``False`` when the dataset already holds it
        or a live process (of this host) claimed it. Claims of dead processes are broken; :meth:`release` ends one.
        A claim saves duplicate work; the commit-time check of :data:`~raven.data.layout.EPISODE_KEY` makes duplicates impossible.
        """
        claim_dir = self.root / CLAIM_DIR
        claim_dir.mkdir(exist_ok=True)
        path = claim_dir / _claim_name(key)
        with self._lock():
            current = read_meta(self.root)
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
                if not entry.startswith(TMP_PREFIX + host + "-"):
                    continue
                try:
                    pid = int(entry[len(TMP_PREFIX + host + "-") :].split("-", 1)[0])
                except ValueError:
                    continue
                if not _pid_alive(pid):
                    with contextlib.suppress(OSError):
                        (d / entry).unlink()

    def _merge_meta(self, current: dict[str, Any], meta: DatasetMeta) -> None:
        has_episodes = bool(list_episode_files(self.root))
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
        for index, rel in list_episode_files(self.root):
            entry = known.get(rel)
            if entry is None:
                try:
                    with h5py_module().File(self.root / rel, "r") as f:
                        check_episode_structure(f, rel)
                        summary = episode_summary(f)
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
            current = read_meta(self.root)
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
            files = list_episode_files(self.root)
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
    return hashlib.sha1(key.encode()).hexdigest()[:20]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError as exc:
        return exc.errno == errno.EPERM
    return True
