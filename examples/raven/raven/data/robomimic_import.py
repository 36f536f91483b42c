"""Convert robomimic / MimicGen HDF5 demonstrations into the RAVEN episode format.

robomimic and MimicGen files store, per demonstration ``data/demo_i``, the flattened MuJoCo
``states`` (T, 1 + nq + nv), the OSC ``actions`` (T, 7 per arm) and image/low-dim ``obs``, plus
the environment's construction arguments as JSON in ``data.attrs["env_args"]`` and the scene XML
in ``data/demo_i.attrs["model_file"]``. They store no camera parameters, so the importer

1. reads the file (:class:`RobomimicFile`),
2. replays each demonstration in a robosuite environment built from ``env_args``, re-rendering the
   requested cameras with their intrinsics and camera-to-world extrinsics at every step and turning
   each recorded OSC command into an absolute end-effector target (:mod:`raven.sim.replay`:
   :func:`~raven.sim.replay.make_env_from_env_args`, :func:`~raven.sim.replay.replay_demo`),
3. writes one episode per demonstration with :class:`raven.data.DatasetWriter`, keyed by
   :func:`demo_key` so that an interrupted import resumes and a demonstration is never written twice.

robosuite is imported lazily: :mod:`raven.data` works without it.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from raven.sim.replay import check_env_args, make_env_from_env_args, replay_demo

from .writer import DatasetMeta, DatasetWriter

__all__ = [
    "DEFAULT_CAMERAS",
    "RobomimicFile",
    "demo_key",
    "import_robomimic",
]

DEFAULT_CAMERAS = ("agentview", "robot0_eye_in_hand")


def _demo_sort_key(name: str) -> tuple[int, str]:
    m = re.search(r"(\d+)$", name)
    return (int(m.group(1)) if m else -1, name)


def _decode(value: Any) -> str:
    return value.decode("utf-8") if isinstance(value, (bytes, np.bytes_)) else str(value)


# --------------------------------------------------------------------------------------
# the source file
# --------------------------------------------------------------------------------------


class RobomimicFile:
    """Read access to a robomimic / MimicGen HDF5 file.

    Args:
        path: the ``.hdf5`` file.

    Attributes:
        env_meta: ``{"env_name", "env_kwargs", "type", ...}`` from ``data.attrs["env_args"]``; files in
            robosuite's raw demonstration layout (``data.attrs["env"]`` + ``["env_info"]``) are accepted too.
        demos: demonstration group names (``demo_0``, ``demo_1``, ...) in numeric order.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        import h5py

        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"input: {str(self.path)!r} is not a file")
        self._f = h5py.File(self.path, "r")
        if "data" not in self._f:
            self._f.close()
            raise ValueError(f"input: {self.path.name} has no 'data' group (not a robomimic/MimicGen file)")
        attrs = self._f["data"].attrs
        if "env_args" in attrs:
            meta = json.loads(_decode(attrs["env_args"]))
        elif "env_info" in attrs and "env" in attrs:  # robosuite's own demo.hdf5 (collect_human_demonstrations.py)
            info = json.loads(_decode(attrs["env_info"]))
            info.pop("env_name", None)  # env_info repeats the name: it is make()'s first argument, not a keyword
            meta = {"env_name": _decode(attrs["env"]), "type": 1, "env_kwargs": info, "format": "robosuite",
                    "env_version": _decode(attrs["repository_version"]) if "repository_version" in attrs else None}
        else:
            self._f.close()
            raise ValueError(f"input: {self.path.name} lacks data.attrs['env_args'] (the environment's construction arguments)")
        if meta.get("type", 1) != 1:
            self._f.close()
            raise ValueError(f"input: env_args type {meta.get('type')!r} is not a robosuite environment (type 1)")
        if "env_name" not in meta:
            self._f.close()
            raise ValueError("input: env_args has no 'env_name'")
        meta.setdefault("env_kwargs", {})
        self.env_meta: dict[str, Any] = meta
        self.demos = sorted((k for k in self._f["data"].keys() if k.startswith("demo")), key=_demo_sort_key)

    def filter(self, key: str) -> list[str]:
        """Demo names listed under ``mask/<key>`` (robomimic's filter keys, e.g. ``train``, ``valid``)."""
        if "mask" not in self._f or key not in self._f["mask"]:
            have = list(self._f["mask"].keys()) if "mask" in self._f else []
            raise ValueError(f"filter_key: {key!r} is not in the file's masks {have}")
        names = [_decode(n) for n in self._f["mask"][key][()]]
        return sorted(names, key=_demo_sort_key)

    def demo(self, name: str) -> dict[str, Any]:
        """``{"states": (T, S), "actions": (T, A), "model_file": str | None, "obs": {key: array}, "attrs": dict}``."""
        if name not in self._f["data"]:
            raise ValueError(f"demo: {name!r} is not in {self.path.name}")
        g = self._f["data"][name]
        for key in ("states", "actions"):
            if key not in g:
                raise ValueError(f"{self.path.name}: data/{name} has no {key!r} (needed to replay the demonstration)")
        states = np.asarray(g["states"][()], dtype=np.float64)
        actions = np.asarray(g["actions"][()], dtype=np.float64)
        if states.ndim != 2 or actions.ndim != 2 or states.shape[0] != actions.shape[0] or states.shape[0] == 0:
            raise ValueError(
                f"{self.path.name}: data/{name}: expected states (T, S) and actions (T, A) with the same T >= 1, "
                f"got {states.shape} and {actions.shape}"
            )
        obs = {}
        if "obs" in g:
            for k in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"):
                if k in g["obs"]:
                    obs[k] = np.asarray(g["obs"][k][()], dtype=np.float64)
        attrs = {k: (_decode(v) if isinstance(v, (bytes, str, np.bytes_)) else np.asarray(v).tolist()) for k, v in g.attrs.items()}
        model = attrs.pop("model_file", None)
        return {"states": states, "actions": actions, "model_file": model, "obs": obs, "attrs": attrs}

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "RobomimicFile":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# --------------------------------------------------------------------------------------
# the import
# --------------------------------------------------------------------------------------


def demo_key(source: Path, name: str) -> str:
    """The ``episode_key`` of an imported demonstration: the source file's name and size and the demo's name,
    so the same file imported twice (or an interrupted import resumed) never gives a demonstration twice."""
    return f"demo:{source.name}:{source.stat().st_size}:{name}"


def _episode_metadata(env_meta: Mapping[str, Any], source: str, name: str, report: dict[str, Any], attrs: dict[str, Any],
                      key: str | None = None) -> dict[str, Any]:
    return {
        "task": env_meta["env_name"],
        "episode_key": key,
        "source_file": source,
        "source_demo": name,
        "success": report["success"],
        "replay": report,
        "source_attrs": attrs,
    }


_WORKER: dict[str, Any] = {}


def _worker_init(config: dict[str, Any]) -> None:
    _WORKER["config"] = config
    _WORKER["src"] = RobomimicFile(config["input"])
    _WORKER["env"] = make_env_from_env_args(_WORKER["src"].env_meta)
    _WORKER["writer"] = DatasetWriter(config["out"], compression=config["compression"])


def _worker_run(name: str) -> tuple[str, int | None, dict[str, Any]]:
    cfg, src, env, writer = _WORKER["config"], _WORKER["src"], _WORKER["env"], _WORKER["writer"]
    key = demo_key(src.path, name)
    if not writer.claim(key):  # already imported, or being imported by another process
        return name, None, {"skipped": True}
    try:
        demo = src.demo(name)
        episode, report = replay_demo(env, demo, cfg["cameras"], cfg["height"], cfg["width"], where=f"{src.path.name}:{name}",
                                      use_current_model=cfg.get("use_current_model", False))
        episode.metadata = _episode_metadata(src.env_meta, src.path.name, name, report, demo["attrs"], key)
        episode.validate()
        return name, writer.add_episode(episode), report
    finally:
        writer.release(key)


def import_robomimic(
    input_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    cameras: Sequence[str] = DEFAULT_CAMERAS,
    height: int = 84,
    width: int = 84,
    *,
    max_episodes: int | None = None,
    demos: Iterable[str] | None = None,
    filter_key: str | None = None,
    compression: str | None = "gzip",
    workers: int = 1,
    progress: bool = True,
    use_current_model: bool = False,
) -> dict[str, Any]:
    """Convert a robomimic / MimicGen HDF5 file into a RAVEN dataset directory (appending if it exists).

    Files in robosuite's own demonstration layout (``collect_human_demonstrations.py``: ``env`` and
    ``env_info`` attributes, ``model_file`` per demo) are accepted too. Demonstrations already in the dataset
    (same source file, same demo: :func:`demo_key`) are skipped, so running the import again resumes it.

    Args:
        input_path: the ``.hdf5`` file.
        out_dir: dataset directory to write.
        cameras: cameras to render (names in the robosuite scene).
        height, width: image size to render at.
        max_episodes: convert at most this many demonstrations.
        demos: explicit demonstration names (default: all, in numeric order).
        filter_key: only the demonstrations of ``mask/<filter_key>`` (robomimic filter keys).
        compression: ``"gzip"``, ``"lzf"`` or ``None`` for the images.
        workers: number of processes (spawned, each with its own simulator and renderer). With more than
            one, episodes are numbered in the order they finish; ``source_demo`` in their metadata names them.
        progress: show a progress bar (tqdm).
        use_current_model: replay on the current robosuite model instead of each demo's stored XML
            (:func:`raven.sim.replay.replay_demo`).

    Returns:
        A dict: ``episodes`` (the indices written, ``None`` for a skipped demo), ``demos`` (their names,
        same order), ``reports`` (per-demo replay reports) and ``skipped`` (demos already in the dataset).
    """
    for name, v in (("height", height), ("width", width), ("workers", workers)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name}: expected a positive int, got {v!r}")
    if isinstance(cameras, str):
        cameras = [cameras]
    cameras = list(cameras)
    if not cameras or len(set(cameras)) != len(cameras):
        raise ValueError(f"cameras: expected distinct camera names, got {cameras}")
    if max_episodes is not None and (not isinstance(max_episodes, (int, np.integer)) or max_episodes < 1):
        raise ValueError(f"max_episodes: expected a positive int or None, got {max_episodes!r}")
    with RobomimicFile(input_path) as src:
        names = list(demos) if demos is not None else (src.filter(filter_key) if filter_key else src.demos)
        if max_episodes is not None:
            names = names[: int(max_episodes)]
        if not names:
            raise ValueError(f"input: no demonstrations selected in {src.path.name}")
        env_meta = src.env_meta
    kw = env_meta.get("env_kwargs", {})
    meta = DatasetMeta(
        task=env_meta["env_name"],
        control_freq=kw.get("control_freq", 20),
        camera_models={c: "pinhole" for c in cameras},
        metadata={
            "source": "robomimic",
            "env_args": env_meta,
            "importer": {"cameras": cameras, "height": int(height), "width": int(width), "targets": "osc_goal_from_commands"},
        },
    )
    # create / check meta.json before anything is rendered
    created = not Path(out_dir).exists()
    try:
        existing = DatasetWriter(out_dir, meta, compression=compression).meta
        check_env_args(env_meta)
    except BaseException:
        if created:  # leave no empty dataset behind a refused or failed import
            _remove_empty_dataset(Path(out_dir))
        raise
    for c in cameras:
        have = existing["cameras"].get(c, {})
        if have.get("height", height) != height or have.get("width", width) != width:
            raise ValueError(
                f"height/width: the dataset at {str(out_dir)!r} has camera {c!r} at "
                f"{have.get('height')}x{have.get('width')}, got {height}x{width}"
            )
    config = {"input": str(input_path), "out": str(out_dir), "cameras": cameras, "height": int(height),
              "width": int(width), "compression": compression, "use_current_model": bool(use_current_model)}
    bar = None
    if progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=len(names), desc=f"import {Path(input_path).name}", unit="demo")
        except ImportError:  # pragma: no cover
            bar = None
    results: dict[str, tuple[int, dict[str, Any]]] = {}
    try:
        if workers == 1:
            try:
                _worker_init(config)
                for name in names:
                    n, index, report = _worker_run(name)
                    results[n] = (index, report)
                    if bar is not None:
                        bar.update(1)
            finally:  # also after a failed init (the file may be open, the simulator not built)
                for key in ("env", "src"):
                    obj = _WORKER.pop(key, None)
                    if obj is not None:
                        obj.close()
                _WORKER.clear()
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            ctx = mp.get_context("spawn")  # a fresh EGL context per process
            with ProcessPoolExecutor(min(workers, len(names)), mp_context=ctx, initializer=_worker_init, initargs=(config,)) as pool:
                futures = [pool.submit(_worker_run, name) for name in names]
                for fut in as_completed(futures):
                    n, index, report = fut.result()
                    results[n] = (index, report)
                    if bar is not None:
                        bar.update(1)
    except BaseException:
        if created:
            _remove_empty_dataset(Path(out_dir))
        raise
    finally:
        if bar is not None:
            bar.close()
    return {"episodes": [results[n][0] for n in names], "demos": names, "reports": [results[n][1] for n in names],
            "skipped": [n for n in names if results[n][1].get("skipped")]}


def _remove_empty_dataset(root: Path) -> None:
    """Delete a dataset directory this import created if it holds no episode (meta.json, lock, empty folders)."""
    import shutil

    from .reader import list_episode_files

    if root.is_dir() and not list_episode_files(root):
        shutil.rmtree(root, ignore_errors=True)
