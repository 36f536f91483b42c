"""Collect scripted-expert demonstrations into a RAVEN dataset, in parallel worker processes.

Each worker process owns one :class:`~raven.sim.env.RavenSimEnv` (its own EGL context: ``MUJOCO_GL=egl`` is set in
the worker before robosuite is imported) and runs seeded episodes with the task's expert
(:func:`raven.sim.experts.run_episode`), streaming every step to the dataset through
:meth:`raven.data.DatasetWriter.record_episode`; unsuccessful episodes are discarded, successful ones committed
atomically. Episode ``k`` of a run uses seed ``seed + k``; the seed is stored in every episode's metadata, so a run on
an existing dataset skips the seeds already there (resumable: an interrupted collection keeps every finished
episode, and running the same command again completes it).

``collect(task, episodes, out)`` keeps going until the dataset holds ``episodes`` successful episodes of the seed
range ``seed, seed + 1, ...`` (or ``max_attempts`` seeds were tried).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from raven.sim.action_noise import ActionNoise  # numpy and torch only
from raven.sim.cameras import run_with_render_retries  # numpy only: importing it does not import robosuite

__all__ = ["EXPERT_ARRIVAL", "CollectResult", "EpisodeOutcome", "collect", "existing_seeds"]

#: how the expert of a disturbed collection decides it has arrived (``metadata["expert_arrival"]`` of the dataset and
#: of each episode): against the disturbed target the arm tracks (:attr:`raven.sim.experts.Expert.disturbance`).
#: Disturbed datasets without it were collected by an expert that waited out each phase it could not reach.
EXPERT_ARRIVAL = "executed target"


def _disturbance_metadata(action_noise: dict[str, float] | None) -> dict[str, Any]:
    """The metadata entries of the disturbance (the dataset's and each episode's): ``action_noise``, and with a
    disturbance how its expert arrives (:data:`EXPERT_ARRIVAL`)."""
    if not action_noise:
        return {"action_noise": action_noise}
    return {"action_noise": action_noise, "expert_arrival": EXPERT_ARRIVAL}


@dataclass
class EpisodeOutcome:
    """What one worker reports for one seed."""

    seed: int
    success: bool
    steps: int
    index: int | None
    seconds: float
    corrupted_frames: int = 0
    skipped: bool = False  # another writer holds (or claimed) this seed: nothing was written
    render_retries: int = 0  # times the episode ran again in a rebuilt environment after a RenderError


@dataclass
class CollectResult:
    """Summary of a :func:`collect` run.

    Attributes:
        out: the dataset directory.
        written: episodes written by this run.
        skipped: seeds skipped because the dataset already had them (or another collection claimed them).
        failed_seeds: seeds whose expert episode did not succeed (not written).
        total: successful episodes of the seed range in the dataset after the run.
        seconds: wall time.
        outcomes: per-seed reports of this run, in completion order.
    """

    out: Path
    written: int = 0
    skipped: int = 0
    failed_seeds: list[int] = field(default_factory=list)
    total: int = 0
    seconds: float = 0.0
    outcomes: list[EpisodeOutcome] = field(default_factory=list)


def existing_seeds(out: str | os.PathLike) -> set[int]:
    """Seeds of the successful episodes already in a dataset (empty if there is no dataset)."""
    root = Path(out)
    if not (root / "meta.json").exists():
        return set()
    from raven.data import EpisodeDataset

    import warnings

    seeds = set()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # damaged files are reported once, by DatasetWriter
        ds = EpisodeDataset(root, check=True, skip_damaged=True)
    with ds:
        for i in range(len(ds)):
            meta = ds.episode_metadata(i)
            if meta.get("success") and meta.get("seed") is not None:
                seeds.add(int(meta["seed"]))
    return seeds


def seed_key(seed: int) -> str:
    """The ``episode_key`` of a collected episode: a dataset holds one episode per seed, whatever the writers."""
    return f"seed:{int(seed)}"


# ---------------------------------------------------------------------- worker side
_WORKER: dict[str, Any] = {}


def _worker_init(config: dict[str, Any]) -> None:
    os.environ["MUJOCO_GL"] = config.get("mujoco_gl") or "egl"
    if os.environ["MUJOCO_GL"] == "egl":
        os.environ["PYOPENGL_PLATFORM"] = "egl"
    for p in reversed(config.get("sys_path", [])):
        if p not in sys.path:
            sys.path.insert(0, p)
    from raven.data import DatasetWriter

    _build_env(config)
    _WORKER["writer"] = DatasetWriter(config["out"], compression=config["compression"])
    _WORKER["config"] = config


def _build_env(config: dict[str, Any]) -> None:
    """Build this worker's environment (and its viewpoint perturber) into ``_WORKER``."""
    from raven.sim.env import RavenSimEnv

    env = RavenSimEnv(
        config["task"],
        config["robots"],
        config["cameras"],
        config["height"],
        config["width"],
        render=True,
        control_mode=config["control_mode"],
        horizon=config["horizon"],
        fast_render=config["fast_render"],
    )
    _WORKER["env"] = env
    _WORKER.pop("perturber", None)
    if config.get("viewpoint"):
        from raven.sim.viewpoint import agentview_perturber

        _WORKER["perturber"] = agentview_perturber(env)


def _worker_configure(config: dict[str, Any]) -> None:
    """Pool initializer: only stores the config. The environment is built by the first task, so a failure there
    (a bad task option, no EGL) reaches the parent through the task's result instead of making the pool
    respawn failing workers forever."""
    _WORKER["pending_config"] = config


def _worker_run(seed: int) -> EpisodeOutcome:
    if "env" not in _WORKER:
        _worker_init(_WORKER["pending_config"])

    writer = _WORKER["writer"]
    config = _WORKER["config"]
    start = time.perf_counter()
    if not writer.claim(seed_key(seed)):  # another collection wrote it or is running it
        return EpisodeOutcome(seed=int(seed), success=False, steps=0, index=None, seconds=0.0, skipped=True)
    try:
        def rebuild() -> None:
            # A broken render context (every re-render corrupted): the episode was discarded; it runs again
            # from its seed in a rebuilt environment, as evaluation does.
            _WORKER.pop("env").close()
            _build_env(config)

        outcome, attempt = run_with_render_retries(
            lambda attempt: _run_claimed(_WORKER["env"], writer, config, seed, start, attempt), rebuild,
            config["render_retries"], episode=f"seed {seed}")
        outcome.render_retries = attempt
        return outcome
    finally:
        writer.release(seed_key(seed))


def _run_claimed(env: Any, writer: Any, config: dict[str, Any], seed: int, start: float,
                 render_retries: int = 0) -> EpisodeOutcome:
    from raven.sim.experts import make_expert, run_episode

    corrupted_before = env.corrupted_frames
    viewpoint = None
    if "perturber" in _WORKER:  # the agent-view camera orbited for this episode (seeded by the episode seed)
        import numpy as np

        yaw, pitch = _WORKER["perturber"].perturb(env.sim, np.random.default_rng(seed))
        viewpoint = {"yaw_deg": float(np.rad2deg(yaw)), "pitch_deg": float(np.rad2deg(pitch))}
    expert = make_expert(env, seed=seed)
    metadata = {
        "task": env.task,
        "seed": int(seed),
        "source": "raven.sim.collect",
        "expert": type(expert).__name__,
        "env_args": env.env_args,
        "cameras": list(env.camera_names),
        "image_size": [env.height, env.width],
        "horizon": env.horizon,
        "viewpoint": viewpoint,
        "episode_key": seed_key(seed),
        **_disturbance_metadata(config.get("action_noise")),
    }
    if render_retries:
        metadata["render_retries"] = int(render_retries)
    rec = writer.record_episode(metadata)
    try:
        noise = ActionNoise(**config["action_noise"]) if config.get("action_noise") else None
        result = run_episode(env, seed, expert=expert, settle_steps=config["settle_steps"], on_step=rec.add_step,
                             action_noise=noise)
    except BaseException:
        rec.discard()
        raise
    rec.metadata.update(
        success=bool(result.success),
        num_steps=int(result.steps),
        corrupted_frames=int(env.corrupted_frames - corrupted_before),
    )
    index = None
    if result.success:
        index = rec.commit()  # None: another writer committed this seed first (nothing written)
    else:
        rec.discard()
    return EpisodeOutcome(
        seed=int(seed),
        success=bool(result.success),
        skipped=bool(result.success and index is None),
        steps=int(result.steps),
        index=index,
        seconds=time.perf_counter() - start,
        corrupted_frames=int(env.corrupted_frames - corrupted_before),
    )


def _worker_close() -> None:
    env = _WORKER.pop("env", None)
    if env is not None:
        env.close()
    _WORKER.clear()


# ---------------------------------------------------------------------- driver
def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def _check_existing(out: Path, task: str, cameras: Sequence[str], height: int, width: int,
                    action_noise: dict[str, float] | None = None) -> None:
    """Refuse to append to a dataset of another task / cameras / resolution / action noise (clear error before any
    work)."""
    import json

    meta_path = out / "meta.json"
    if not meta_path.exists():
        return
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    if meta.get("task") not in (None, task):
        raise ValueError(f"out: {str(out)!r} holds task {meta['task']!r}, not {task!r}")
    have = meta.get("cameras") or {}
    if have and set(have) != set(cameras):
        raise ValueError(f"cameras: {str(out)!r} has cameras {sorted(have)}, got {sorted(cameras)}")
    for name, info in have.items():
        size = (info.get("height"), info.get("width"))
        if size != (None, None) and size != (height, width):
            raise ValueError(f"height/width: {str(out)!r} has {name} images of {size}, got {(height, width)}")
    have_noise = (meta.get("metadata") or {}).get("action_noise")
    if have_noise != action_noise:
        raise ValueError(f"action_noise: {str(out)!r} was collected with action noise {have_noise}, got {action_noise}")
    if action_noise and (meta.get("metadata") or {}).get("expert_arrival") != EXPERT_ARRIVAL:
        raise ValueError(
            f"out: {str(out)!r} was collected with action noise by an expert that measured its arrival against the "
            "undisturbed goal (before 2026-12-24), so its episodes wait out the phases the disturbed arm cannot "
            "reach; the current expert's would not. Appending would mix the two: collect into a new directory")


def collect(
    task: str,
    episodes: int,
    out: str | os.PathLike,
    *,
    workers: int = 2,
    cameras: Sequence[str] | None = None,
    height: int = 84,
    width: int = 84,
    robots: str | Sequence[str] = "Panda",
    seed: int = 0,
    max_attempts: int | None = None,
    control_mode: str = "delta",
    horizon: int | None = None,
    settle_steps: int = 0,
    fast_render: bool = True,
    compression: str | None = "gzip",
    progress: bool = True,
    start_method: str = "spawn",
    viewpoint: bool = False,
    render_retries: int = 2,
    action_noise: ActionNoise | None = None,
) -> CollectResult:
    """Collect ``episodes`` successful expert episodes of ``task`` into the dataset directory ``out``.

    Args:
        task: task name (see :func:`raven.sim.tasks.task_names`).
        episodes: number of successful episodes the dataset should hold for this seed range.
        out: dataset directory (created, or appended to / resumed if it exists).
        workers: worker processes; ``0`` runs in this process (debugging).
        cameras: cameras to render; the task defaults if ``None``.
        height: image height.
        width: image width.
        robots: robot name(s).
        seed: first seed; episode attempts use ``seed, seed + 1, ...``.
        max_attempts: at most this many seeds are tried in this run (default ``2 * episodes + 10``).
        control_mode: ``"delta"`` or ``"absolute"`` (:class:`~raven.sim.env.RavenSimEnv`).
        horizon: episode step limit (task default if ``None``).
        settle_steps: steps recorded after the first success.
        fast_render: disable multisampling (faster on a CPU renderer).
        compression: RGB compression of the episode files (``"gzip"``, ``"lzf"``, ``None``).
        progress: show a tqdm progress bar.
        start_method: multiprocessing start method (``"spawn"`` is safe with EGL; ``"fork"`` starts faster).
        viewpoint: orbit the agent-view camera at every reset (+-40 deg yaw, +-20 deg pitch about the point its
            optical axis meets the table; :mod:`raven.sim.viewpoint`), seeded by the episode seed.
        render_retries: how many times an episode whose frames could not be rendered
            (:class:`raven.sim.cameras.RenderError`, a broken render context) runs again from its seed in a
            rebuilt environment before the collection fails; a retried episode's metadata records
            ``render_retries``.
        action_noise: disturb the executed actions while recording the expert's (DART,
            :mod:`raven.sim.action_noise`); seeded by the episode seed; stored in the dataset's and every episode's
            metadata (``action_noise``). A dataset is only appended to with the noise it was collected with.

    Returns:
        A :class:`CollectResult`.
    """
    from raven.sim.tasks import get_task

    spec = get_task(task)
    _check_int("episodes", episodes, 1)
    _check_int("workers", workers, 0)
    _check_int("seed", seed, 0)
    if max_attempts is None:
        max_attempts = 2 * episodes + 10
    _check_int("max_attempts", max_attempts, 1)
    _check_int("settle_steps", settle_steps, 0)
    _check_int("render_retries", render_retries, 0)
    if action_noise is not None and not isinstance(action_noise, ActionNoise):
        raise TypeError(f"action_noise: expected an ActionNoise or None, got {type(action_noise).__name__}")
    noise_dict = action_noise.to_dict() if action_noise is not None and action_noise.active else None
    cams = list(spec.cameras if cameras is None else ([cameras] if isinstance(cameras, str) else cameras))
    out_path = Path(out)
    _check_existing(out_path, spec.name, cams, height, width, noise_dict)

    from raven.data import DatasetMeta, DatasetWriter

    robots_list = [robots] * spec.num_robots if isinstance(robots, str) else list(robots)
    robot_names = [f"robot{i}" for i in range(len(robots_list))]
    # create (or check) the dataset and its meta.json once, before the workers append to it
    DatasetWriter(
        out_path,
        DatasetMeta(
            task=spec.name,
            control_freq=20.0,
            camera_models={c: "pinhole" for c in cams},
            robot_names=robot_names,
            metadata={
                "source": "raven.sim.collect",
                "robots": robots_list,
                "control_mode": control_mode,
                "image_size": [height, width],
                "viewpoint_perturbation": bool(viewpoint),
                **_disturbance_metadata(noise_dict),
            },
        ),
        compression=compression,
    )
    done = existing_seeds(out_path)
    config = {
        "task": spec.name,
        "robots": robots_list,
        "cameras": cams,
        "height": height,
        "width": width,
        "control_mode": control_mode,
        "horizon": horizon,
        "fast_render": fast_render,
        "out": str(out_path),
        "compression": compression,
        "settle_steps": settle_steps,
        "viewpoint": bool(viewpoint),
        "render_retries": render_retries,
        "action_noise": noise_dict,
        "mujoco_gl": os.environ.get("MUJOCO_GL", "egl"),
        "sys_path": list(sys.path),
    }
    result = CollectResult(out=out_path)
    start = time.perf_counter()

    # the seed range: the first `episodes` successful seeds from `seed` on
    have = len([s for s in done if s >= seed])
    needed = max(0, episodes - have)

    def seeds():
        s = seed
        while True:
            if s in done:
                result.skipped += 1
            else:
                yield s
            s += 1

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=episodes, initial=min(have, episodes), desc=f"collect {spec.name}", unit="ep", dynamic_ncols=True)

    def report(outcome: EpisodeOutcome) -> None:
        result.outcomes.append(outcome)
        if outcome.skipped:
            result.skipped += 1
        elif outcome.success:
            result.written += 1
            if bar is not None:
                bar.update(1)
        else:
            result.failed_seeds.append(outcome.seed)
        if bar is not None:
            bar.set_postfix(tried=len(result.outcomes), failed=len(result.failed_seeds), refresh=False)

    gen = seeds()
    attempts = 0
    try:
        if needed == 0:
            pass
        elif workers == 0:
            _worker_init(config)
            try:
                while result.written < needed and attempts < max_attempts:
                    attempts += 1
                    report(_worker_run(next(gen)))
            finally:
                _worker_close()
        else:
            ctx = mp.get_context(start_method)
            with ctx.Pool(processes=workers, initializer=_worker_configure, initargs=(config,)) as pool:
                pending: list[Any] = []
                while True:
                    # keep at most `workers` episodes in flight, and no more than could still be needed
                    while (
                        len(pending) < workers
                        and attempts < max_attempts
                        and result.written + len(pending) < needed
                    ):
                        attempts += 1
                        pending.append(pool.apply_async(_worker_run, (next(gen),)))
                    if not pending:
                        break
                    ready = [p for p in pending if p.ready()]
                    if not ready:
                        time.sleep(0.05)
                        continue
                    for p in ready:
                        pending.remove(p)
                        report(p.get())
                pool.close()
                pool.join()
    finally:
        if bar is not None:
            bar.close()
    result.total = len([s for s in existing_seeds(out_path) if s >= seed])  # counted on disk: other writers too
    result.seconds = time.perf_counter() - start
    return result
