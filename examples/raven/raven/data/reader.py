"""Reading RAVEN episode datasets: :class:`EpisodeDataset` (a dataset directory) and :func:`read_episode` (one file).

The layout read here is :mod:`raven.data.layout`'s; :mod:`raven.data.writer` writes it. Every episode file is
checked when first opened: its structure (:func:`check_episode_structure`: groups, camera parameters, format
version) and its values (:func:`raven.data.check.check_episode_values`). Hidden temporary files of writers are
never listed (:func:`list_episode_files`), so a reader sees finished episodes only.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import warnings
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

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
    known_camera_models,
)
from .layout import (
    ACTION_FIELDS,
    CAMERA_PARAM_FIELDS,
    EPISODE_DIR,
    EPISODE_KEY,
    EPISODE_PATTERN,
    META_FILE,
    ROBOT_FIELDS,
    DatasetFormatError,
    MissingCameraParametersError,
    h5py_module,
)

__all__ = [
    "EpisodeDataset",
    "check_episode_structure",
    "episode_summary",
    "list_episode_files",
    "read_episode",
    "read_meta",
]


# --------------------------------------------------------------------------------------
# one episode file
# --------------------------------------------------------------------------------------

def check_episode_structure(f: Any, where: str) -> None:
    """Structural check of an open episode file (``where`` names it in errors).

    Raises:
        MissingCameraParametersError: a camera lacks ``rgb``, ``intrinsics``, ``extrinsics`` or its model.
        DatasetFormatError: another format or version, an unknown camera model or image convention, or a
            robot or action group without its fields.
    """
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
        if grp.attrs["model"] not in known_camera_models():
            raise DatasetFormatError(f"{where}: camera {name!r} has model {grp.attrs['model']!r}, "
                                     f"expected one of {sorted(known_camera_models())}")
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
    check_episode_structure(f, where)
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
    with h5py_module().File(path, "r") as f:
        return _load_episode_from_file(f, path.name)


# --------------------------------------------------------------------------------------
# the dataset directory
# --------------------------------------------------------------------------------------


def read_meta(root: Path) -> dict[str, Any]:
    """The content of ``root/meta.json``, checked for format and version.

    Raises:
        DatasetFormatError: ``root`` is missing, is a file (a robomimic file gets a
            :class:`MissingCameraParametersError` with the import command), has no valid ``meta.json``, or is of
            another format or a newer version.
    """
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
        with h5py_module().File(path, "r") as f:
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


def list_episode_files(root: Path) -> list[tuple[int, str]]:
    """``(index, "episodes/episode_XXXXXX.h5")`` of the finished episode files of ``root``, by index.

    Hidden temporary files of writers do not match :data:`~raven.data.layout.EPISODE_PATTERN` and are never listed.
    """
    d = root / EPISODE_DIR
    if not d.is_dir():
        return []
    out = []
    for entry in os.listdir(d):
        m = EPISODE_PATTERN.match(entry)
        if m:
            out.append((int(m.group(1)), f"{EPISODE_DIR}/{entry}"))
    return sorted(out)


def episode_summary(f: Any) -> dict[str, Any]:
    """What ``meta.json`` indexes of an open (structurally checked) episode file.

    Returns:
        A dict with ``num_steps``; ``cameras``, name -> ``{"model", "height", "width"}``; ``robots``,
        name -> ``{"gripper_dim"}``; ``success``; and ``key``, the episode's :data:`~raven.data.layout.EPISODE_KEY`.
    """
    meta = json.loads(f.attrs.get("metadata", "{}"))
    return {
        "num_steps": int(f.attrs["num_steps"]),
        "cameras": {n: {"model": str(g.attrs["model"]), "height": int(g["rgb"].shape[1]), "width": int(g["rgb"].shape[2])} for n, g in f["cameras"].items()},
        "robots": {n: {"gripper_dim": int(g["gripper"].shape[1])} for n, g in f["robots"].items()},
        "success": meta.get("success"),
        "key": meta.get(EPISODE_KEY),
    }


# --------------------------------------------------------------------------------------
# the dataset
# --------------------------------------------------------------------------------------


#: the key of an episode ``meta.json`` does not list, until it is read from the episode file
_NOT_INDEXED = object()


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
        self._meta = read_meta(self.root)
        files = list_episode_files(self.root)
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
        self._keys: list[Any] = [known[rel].get("key") if rel in known else _NOT_INDEXED for rel in self._files]
        self._handles: dict[int, Any] = {}
        self._rgb: dict[tuple[int, str], Any] = {}  # cached h5py Datasets (a group lookup costs as much as a read)
        self._pid = os.getpid()
        self._checked: set[int] = set()
        cams = self._meta.get("cameras") or {}
        if not cams and self._files:  # meta.json written before any episode: take the first episode's cameras
            from .check import open_episode_file

            with open_episode_file(self.root / self._files[0], self._files[0]) as f:
                check_episode_structure(f, self._files[0])
                cams = episode_summary(f)["cameras"]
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
                        check_episode_structure(f, self._files[i])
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
    def episode_keys(self) -> list[str | None]:
        """The :data:`~raven.data.layout.EPISODE_KEY` of each episode (``"seed:12"``), ``None`` where it has none.

        Read from ``meta.json``'s index, or from the episode file where the index does not list it.
        """
        for i, key in enumerate(self._keys):
            if key is _NOT_INDEXED:
                self._keys[i] = self.episode_metadata(i).get(EPISODE_KEY)
        return [k if isinstance(k, str) else None for k in self._keys]

    def canonical_order(self) -> list[int]:
        """The episode positions sorted by episode key, in natural order (``seed:2`` before ``seed:10``), then
        the episodes without a key by index.

        Parallel writers number episodes in the order they finish (:mod:`raven.sim.collect`), so the on-disk
        index of the episode of a given seed changes from one collection to the next. Training takes its
        episodes, its "first N" and its train/validation split in this order, which depends only on what the
        dataset holds: the same demonstrations give the same run.
        """
        keys = self.episode_keys

        def rank(i: int) -> tuple[Any, ...]:
            key = keys[i]
            if key is None:
                return (1, (), i)
            return (0, tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", key)), i)

        return sorted(range(len(self)), key=rank)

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
