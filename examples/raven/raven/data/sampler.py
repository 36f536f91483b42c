"""Training samples: observation history + action horizon from an episode dataset.

:class:`SequenceDataset` is a ``torch.utils.data.Dataset`` over every ``(episode, t)`` pair.
Sample ``(e, t)`` holds the observations at steps ``t - To + 1 .. t`` and the actions at steps
``t .. t + Ta - 1`` of episode ``e``; indices outside the episode repeat its first / last step,
and ``action_is_pad`` marks the action steps past the end. The dict layout is the
"Training samples" contract of ``DESIGN.md``::

    {"obs": {"cameras": {name: {"rgb": uint8[To, 3, h, w], "intrinsics": float32[To, 3, 3],
                                "extrinsics": float32[To, 4, 4], "distortion": float32[To, 4]}},
             "robots": {arm: {"eef_pos": float32[To, 3], "eef_quat_wxyz": float32[To, 4],
                              "gripper": float32[To, G]}}},
     "action": {arm: {"target_pos": float32[Ta, 3], "target_quat_wxyz": float32[Ta, 4],
                      "gripper": float32[Ta, 1]}},
     "action_is_pad": bool[Ta]}

Images are optionally resized, then cropped: a random window at training (one window per
camera and sample, shared by all history steps), the centred window at evaluation; the
intrinsics follow. Both are geotok's image operations (:mod:`geotok.cameras.image_ops`) on the
camera model of each camera, so a pixel and its ray stay together exactly as in the library.

Low-dimensional streams and camera parameters of the selected episodes are loaded into memory
at construction (a few hundred bytes per step); frames are read from HDF5 on demand, through
handles each DataLoader worker opens for itself.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from geotok.cameras import CameraModel, camera_from_parameters
from geotok.cameras.image_ops import center_crop, random_crop, resize_image

from .reader import EpisodeDataset

__all__ = ["SequenceDataset", "split_episodes"]


def split_episodes(n: int, val_fraction: float = 0.1, seed: int = 0) -> tuple[list[int], list[int]]:
    """Seeded split of episode indices ``0..n-1`` into (train, validation), each sorted.

    ``round(n * val_fraction)`` episodes go to validation, at least one when ``val_fraction > 0``
    and ``n >= 2``, and at least one episode always stays in training.
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n: expected a positive number of episodes, got {n!r}")
    if not 0.0 <= float(val_fraction) < 1.0:
        raise ValueError(f"val_fraction: expected 0 <= val_fraction < 1, got {val_fraction!r}")
    n_val = int(round(n * float(val_fraction)))
    if val_fraction > 0 and n >= 2:
        n_val = max(n_val, 1)
    n_val = min(n_val, n - 1)
    perm = np.random.default_rng(seed).permutation(int(n))
    return sorted(int(i) for i in perm[n_val:]), sorted(int(i) for i in perm[:n_val])


def _pair(name: str, value: Any) -> tuple[int, int] | None:
    if value is None:
        return None
    if isinstance(value, (int, np.integer)):
        value = (int(value), int(value))
    try:
        h, w = (int(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected (height, width), one int, or None; got {value!r}") from exc
    if h < 1 or w < 1:
        raise ValueError(f"{name}: expected positive (height, width), got {(h, w)}")
    return h, w


class SequenceDataset(torch.utils.data.Dataset):
    """Observation-history / action-horizon samples over all ``(episode, t)`` pairs.

    Args:
        source: dataset directory or an :class:`~raven.data.EpisodeDataset`.
        obs_steps: ``To``, observation history length (steps ``t - To + 1 .. t``).
        action_steps: ``Ta``, action horizon (steps ``t .. t + Ta - 1``).
        crop: ``(h, w)`` crop size, one int, or ``None`` for no crop.
        train: random crop if ``True``, centre crop if ``False``.
        episodes: indices of the episodes to use (a split); all by default.
        resize: optional ``(H', W')`` every frame is resized to before cropping (intrinsics scaled).
        cameras: subset/order of camera names; all by default.
        generator: optional ``torch.Generator`` for the random crops; by default torch's global RNG
            (which ``DataLoader`` seeds differently in every worker). Inside a ``DataLoader`` worker a
            given generator is replaced, on first use, by one seeded with ``generator.initial_seed() +
            worker id``: otherwise every worker would inherit the same state and draw the same crops.
        cache_frames: keep every frame read in memory: the first sample of an episode reads all of
            its frames of a camera at once, later ones index that array (robomimic's
            ``hdf5_cache_mode="all"``). Saves most of the loading time of a small dataset (30 Lift
            demonstrations: ~160 MB); each DataLoader worker holds its own copy.
    """

    def __init__(
        self,
        source: str | os.PathLike | EpisodeDataset,
        obs_steps: int = 2,
        action_steps: int = 16,
        crop: tuple[int, int] | int | None = (76, 76),
        train: bool = True,
        episodes: Sequence[int] | None = None,
        resize: tuple[int, int] | int | None = None,
        cameras: Sequence[str] | None = None,
        generator: torch.Generator | None = None,
        cache_frames: bool = False,
    ) -> None:
        super().__init__()
        if isinstance(source, EpisodeDataset):
            self.episodes_dataset = source
        elif isinstance(source, (str, os.PathLike)):
            self.episodes_dataset = EpisodeDataset(Path(source))
        else:
            raise TypeError(f"source: expected a dataset path or EpisodeDataset, got {type(source).__name__}")
        ds = self.episodes_dataset
        for name, v in (("obs_steps", obs_steps), ("action_steps", action_steps)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name}: expected a positive int, got {v!r}")
        self.obs_steps, self.action_steps = int(obs_steps), int(action_steps)
        self.crop = _pair("crop", crop)
        self.resize = _pair("resize", resize)
        self.train = bool(train)
        self.generator = generator
        self._worker_gen: tuple[int, torch.Generator] | None = None
        self.cache_frames = bool(cache_frames)
        self._frame_cache: dict[tuple[int, str], np.ndarray] = {}
        if len(ds) == 0:
            raise ValueError(f"source: the dataset at {str(ds.root)!r} has no episodes")
        if episodes is None:
            episodes = list(range(len(ds)))
        self.episodes = [int(e) for e in episodes]
        for e in self.episodes:
            if not 0 <= e < len(ds):
                raise ValueError(f"episodes: index {e} out of range for {len(ds)} episodes")
        if not self.episodes:
            raise ValueError("episodes: expected at least one episode index, got none")
        if cameras is None:
            cameras = ds.camera_names
        missing = [c for c in cameras if c not in ds.camera_models]
        if missing:
            raise ValueError(f"cameras: {missing} not in the dataset's cameras {ds.camera_names}")
        self.camera_names = list(cameras)
        self.robot_names = ds.robot_names
        self.camera_models = {c: ds.camera_models[c] for c in self.camera_names}
        stored = ds.image_sizes
        self.stored_image_sizes = {c: stored[c] for c in self.camera_names}
        #: camera name to ``(H, W)`` after ``resize`` and before ``crop``
        self.frame_sizes: dict[str, tuple[int, int]] = {}
        #: camera name to the ``(H, W)`` a sample holds (after ``resize`` and ``crop``)
        self.image_sizes: dict[str, tuple[int, int]] = {}
        for c in self.camera_names:
            size = self.resize or self.stored_image_sizes[c]
            if self.crop is not None and (self.crop[0] > size[0] or self.crop[1] > size[1]):
                raise ValueError(f"crop: {self.crop} is larger than camera {c!r}'s images {size}")
            self.frame_sizes[c] = size
            self.image_sizes[c] = self.crop or size

        # -- preload low-dim streams and camera parameters (float64) ----------------------
        lengths = np.array([ds.num_steps(e) for e in self.episodes], dtype=np.int64)
        self.episode_lengths = lengths
        self._offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        low: dict[str, dict[str, dict[str, list[np.ndarray]]]] = {"robots": {}, "actions": {}}
        cams: dict[str, dict[str, list[np.ndarray]]] = {c: {"intrinsics": [], "extrinsics": [], "distortion": []} for c in self.camera_names}
        for e in self.episodes:
            ld = ds.read_low_dim(e)
            for g in ("robots", "actions"):
                for arm, fields in ld[g].items():
                    for k, v in fields.items():
                        low[g].setdefault(arm, {}).setdefault(k, []).append(v)
            cp = ds.read_camera_params(e)
            for c in self.camera_names:
                for k in cams[c]:
                    cams[c][k].append(cp[c][k])
        ds.close()  # no handle survives into forked DataLoader workers
        self._low = {g: {a: {k: np.concatenate(v) for k, v in f.items()} for a, f in arms.items()} for g, arms in low.items()}
        self._cam_params = {c: {k: np.concatenate(v) for k, v in f.items()} for c, f in cams.items()}
        # every (episode position, t) pair
        self._index = np.concatenate(
            [np.stack([np.full(T, j, dtype=np.int64), np.arange(T, dtype=np.int64)], axis=1) for j, T in enumerate(lengths)]
        )

    # ------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self._index.shape[0])

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def gripper_dims(self) -> dict[str, int]:
        """Arm -> number of gripper state values ``G``."""
        return {a: int(f["gripper"].shape[1]) for a, f in self._low["robots"].items()}

    def low_dim_arrays(self) -> dict[str, dict[str, dict[str, np.ndarray]]]:
        """The low-dim streams of this dataset's episodes concatenated over time (float64, for normalization).

        ``{"robots": {arm: {"eef_pos": [N, 3], "eef_quat_wxyz": [N, 4], "gripper": [N, G]}},
        "actions": {arm: {"target_pos": [N, 3], "target_quat_wxyz": [N, 4], "gripper": [N, 1]}}}``.
        """
        return {g: {a: {k: v.copy() for k, v in f.items()} for a, f in arms.items()} for g, arms in self._low.items()}

    def iter_low_dim(self) -> Any:
        """Yield, per episode of this dataset, ``(episode index, {"robots": ..., "actions": ...})`` (float64 views).

        Use it for statistics that must not cross episode borders (for example relative actions
        ``P_t^{-1} T_target[t + k]``).
        """
        for j, e in enumerate(self.episodes):
            sl = slice(int(self._offsets[j]), int(self._offsets[j] + self.episode_lengths[j]))
            yield e, {g: {a: {k: v[sl] for k, v in f.items()} for a, f in arms.items()} for g, arms in self._low.items()}

    def locate(self, index: int) -> tuple[int, int]:
        """``(episode index in the EpisodeDataset, t)`` of sample ``index``."""
        j, t = self._index[index]
        return self.episodes[int(j)], int(t)

    def split(self, val_fraction: float = 0.1, seed: int = 0) -> tuple["SequenceDataset", "SequenceDataset"]:
        """(train, validation) datasets over a seeded split of this dataset's episodes (validation centre-crops)."""
        tr, va = split_episodes(len(self.episodes), val_fraction, seed)
        kw = dict(obs_steps=self.obs_steps, action_steps=self.action_steps, crop=self.crop, resize=self.resize,
                  cameras=self.camera_names, generator=self.generator, cache_frames=self.cache_frames)
        return (
            SequenceDataset(self.episodes_dataset, train=True, episodes=[self.episodes[i] for i in tr], **kw),
            SequenceDataset(self.episodes_dataset, train=False, episodes=[self.episodes[i] for i in va], **kw),
        )

    def _camera(self, name: str, rows: np.ndarray) -> CameraModel:
        """The stored camera model of camera ``name`` at the preloaded steps ``rows`` (batch ``(len(rows),)``, float64).

        Not validated again: the parameters were checked when the episode was written.
        """
        H, W = self.stored_image_sizes[name]
        params = self._cam_params[name]
        return camera_from_parameters(self.camera_models[name], torch.from_numpy(params["intrinsics"][rows]),
                                      torch.from_numpy(params["distortion"][rows]), width=W, height=H, validate=False)

    def _resize_and_crop(self, frames: np.ndarray, camera: CameraModel) -> tuple[torch.Tensor, CameraModel]:
        """``uint8[B, To, H, W, 3]`` frames and their camera (batch ``(B, To)``) -> ``uint8[B, To, 3, h, w]`` and its camera.

        Resized first (if ``resize``), then cropped: the centred window at evaluation, a random one
        per sample at training, the same for every history step of the sample.
        """
        images = torch.from_numpy(frames).permute(0, 1, 4, 2, 3)  # (B, To, 3, H, W), a view
        if self.resize is not None:
            images, camera = resize_image(images, camera, *self.resize)
        if self.crop is not None:
            if self.train:
                images, camera, _ = random_crop(images, camera, *self.crop, generator=self._worker_generator())
            else:
                images, camera = center_crop(images, camera, *self.crop)
        return images.contiguous(), camera

    def _worker_generator(self) -> torch.Generator | None:
        """``self.generator``, decorrelated per DataLoader worker (see the class notes)."""
        if self.generator is None:
            return None
        info = torch.utils.data.get_worker_info()
        if info is None:
            return self.generator
        if self._worker_gen is None or self._worker_gen[0] != info.id:
            gen = torch.Generator().manual_seed(self.generator.initial_seed() + info.id)
            self._worker_gen = (info.id, gen)
        return self._worker_gen[1]

    def _read_rgb(self, episode: int, camera: str, steps: np.ndarray) -> np.ndarray:
        """``uint8[len(steps), H, W, 3]`` frames of one camera, through the in-memory cache when enabled."""
        if not self.cache_frames:
            return self.episodes_dataset.read_rgb(episode, camera, steps)
        frames = self._frame_cache.get((episode, camera))
        if frames is None:
            frames = self._frame_cache[(episode, camera)] = self.episodes_dataset.read_rgb(episode, camera)
        return frames[steps]

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self._fetch([index])[0]

    def __getitems__(self, indices: Sequence[int]) -> list[dict[str, Any]]:
        """The samples at ``indices``, a list of sample dicts (what a ``DataLoader`` fetches for one batch).

        The frames of each camera are resized and cropped for all the samples at once, by one image
        operation on ``(B, To, 3, H, W)`` with one camera model of batch ``(B, To)``: the
        per-sample work of building a camera model and cropping is most of the loading time otherwise.
        A subclass that overrides ``__getitem__`` keeps it: its batches are fetched one sample at a time.
        """
        if type(self).__getitem__ is not SequenceDataset.__getitem__:
            return [self[int(i)] for i in indices]
        return self._fetch(indices)

    def _fetch(self, indices: Sequence[int]) -> list[dict[str, Any]]:
        """The samples at ``indices``, their crops made for all of them at once (see :meth:`__getitems__`)."""
        n = len(self)
        wanted = np.array([int(i) for i in indices], dtype=np.int64)
        bad = wanted[(wanted < -n) | (wanted >= n)]
        if bad.size:
            raise IndexError(f"index: expected -{n} <= index < {n}, got {int(bad[0])}")
        j, times = self._index[wanted].T  # (B,) episode positions and steps
        last = (self.episode_lengths[j] - 1)[:, None]
        off = self._offsets[j][:, None]
        obs_steps = np.clip(times[:, None] + np.arange(1 - self.obs_steps, 1), 0, last)  # (B, To) steps of each episode
        act_raw = times[:, None] + np.arange(self.action_steps)  # (B, Ta)
        pads = act_raw > last
        obs_rows_b = off + obs_steps  # (B, To) rows of the preloaded streams
        act_rows_b = off + np.minimum(act_raw, last)  # (B, Ta)
        episodes = [self.episodes[int(k)] for k in j]

        per_camera = {}
        for c in self.camera_names:
            frames = np.stack([self._read_rgb(e, c, steps) for e, steps in zip(episodes, obs_steps)])  # (B, To, H, W, 3)
            rgb, camera = self._resize_and_crop(frames, self._camera(c, obs_rows_b))
            per_camera[c] = {
                "rgb": rgb,
                "intrinsics": camera.intrinsics.to(torch.float32),
                "extrinsics": torch.from_numpy(self._cam_params[c]["extrinsics"][obs_rows_b].astype(np.float32)),
                "distortion": torch.from_numpy(self._cam_params[c]["distortion"][obs_rows_b].astype(np.float32)),
            }
        robots = {a: {k: torch.from_numpy(v[obs_rows_b].astype(np.float32)) for k, v in f.items()}
                  for a, f in self._low["robots"].items()}
        actions = {a: {k: torch.from_numpy(v[act_rows_b].astype(np.float32)) for k, v in f.items()}
                   for a, f in self._low["actions"].items()}
        return [
            {
                "obs": {
                    "cameras": {c: {k: v[b] for k, v in fields.items()} for c, fields in per_camera.items()},
                    "robots": {a: {k: v[b] for k, v in f.items()} for a, f in robots.items()},
                },
                "action": {a: {k: v[b] for k, v in f.items()} for a, f in actions.items()},
                "action_is_pad": torch.from_numpy(pads[b]),
                "episode": torch.tensor(e, dtype=torch.long),  # the dataset's episode number (names a bad batch)
                "t": torch.tensor(t, dtype=torch.long),
            }
            for b, (e, t) in enumerate(zip(episodes, times.tolist()))
        ]
