"""Seeded closed-loop rollouts of a policy in the robosuite environments, in parallel worker processes.

One episode: ``env.reset(seed)``, ``policy.reset()`` (and the policy's noise generator seeded with the same seed,
so a rollout is reproducible and two runs that differ only in the world frame see the same noise), then ``policy.select_action(obs)`` / ``env.step`` until the
task succeeds or the step limit is reached. Success is "the task was solved at some step" (Diffusion Policy's
max-reward protocol). Episode ``i`` uses seed ``base_seed + i``, so two policies meet the same initial states.
Optional perturbations (composable): the agent-view camera orbited at every reset (viewpoint perturbation) and
the whole world expressed in a random frame (world-frame change).
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import os
import queue as queue_lib
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from raven.errors import UserError, WorkerError, WorkerUserError
from raven.sim.cameras import run_with_render_retries  # numpy only: importing it does not import robosuite

__all__ = ["EvalSettings", "EpisodeResult", "run_episode", "evaluate", "load_policy_from_checkpoint", "make_eval_env",
           "policy_cameras"]


@dataclass
class EvalSettings:
    """What to evaluate and how.

    Attributes:
        checkpoint: checkpoint or run directory.
        task: task name (see :mod:`raven.sim.tasks`).
        episodes: number of rollouts.
        base_seed: episode ``i`` starts from seed ``base_seed + i`` (Diffusion Policy uses 100000+).
        max_steps: step limit; ``None`` takes the task's horizon.
        robots: robot name(s).
        cameras: observed cameras (``None``: the policy's training cameras, else the task defaults).
        height, width: rendered image size (must match what the policy was trained on before its crop).
        workers: parallel processes.
        viewpoint: orbit the agent-view camera at every reset (+-40 deg yaw, +-20 deg pitch).
        world_frame: express observations/actions in a random world frame drawn at every reset.
        videos: how many of the first episodes to record.
        video_dir: where videos go.
        device: torch device of the policy.
        policy_loader: ``module:function`` that loads the policy in each worker,
            ``(checkpoint, device=..., overrides=...) -> policy``.
        overrides: inference settings changed at loading (``section.field=value``).
        env_factory: ``module:function`` that builds each worker's environment, ``(settings, cameras) -> env``.
        render_retries: how many times an episode whose frames could not be rendered
            (:class:`raven.sim.cameras.RenderError`, a broken render context) runs again from its seed, in a
            rebuilt environment, before the evaluation fails.
    """

    checkpoint: str
    task: str = "Lift"
    episodes: int = 50
    base_seed: int = 100_000
    max_steps: int | None = None
    robots: str | list[str] = "Panda"
    cameras: list[str] | None = None
    height: int = 84
    width: int = 84
    workers: int = 1
    viewpoint: bool = False
    world_frame: bool = False
    videos: int = 0
    video_dir: str | None = None
    device: str = "cpu"
    policy_loader: str = "raven.eval.rollout:load_policy_from_checkpoint"
    overrides: tuple[str, ...] = ()
    env_factory: str = "raven.eval.rollout:make_eval_env"
    render_retries: int = 2


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    steps: int
    seconds: float
    video: str | None = None
    lifted: bool = False  # the task's object was lifted at some step (its first stage; RavenSimEnv.object_lifted)
    extra: dict[str, Any] = field(default_factory=dict)


def load_policy_from_checkpoint(path: str, device: str = "cpu", overrides: tuple[str, ...] = ()) -> Any:
    """Load RAVEN or the Diffusion Policy baseline, whichever the checkpoint's config names, with
    inference ``overrides`` (see :data:`raven.checkpoint.INFERENCE_OVERRIDES`)."""
    from raven.checkpoint import load_policy

    return load_policy(path, device=device, overrides=overrides)


def _resolve(spec: str) -> Callable[..., Any]:
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def make_eval_env(settings: EvalSettings, cameras: list[str] | None) -> Any:
    """The robosuite environment of ``settings`` (its task, robots, image size), rendering ``cameras``."""
    from raven.sim.env import make

    return make(settings.task, robots=settings.robots, cameras=cameras, height=settings.height, width=settings.width, render=True)


def policy_cameras(policy: Any) -> list[str] | None:
    """The cameras ``policy`` was trained on (its ``config.model.cameras``), or ``None`` when it names none (then
    the task's default cameras are rendered)."""
    config = getattr(policy, "config", None)
    names = getattr(getattr(config, "model", None), "cameras", None)
    return list(names) if names else None


def run_episode(
    env: Any,
    policy: Any,
    seed: int,
    max_steps: int,
    *,
    video_path: str | Path | None = None,
    video_camera: str | None = None,
    perturber: Any = None,
) -> EpisodeResult:
    """Roll out one seeded episode; optionally write a video with the predicted trajectory drawn in.

    ``perturber(env, rng)`` runs before the reset, drawing from the episode's seeded ``rng``; when it returns
    the ``(yaw, pitch)`` it moved the camera by (radians, the viewpoint perturbation), the result's ``extra``
    records them as ``viewpoint: {yaw_deg, pitch_deg}``, as collection records them in each episode.
    """
    from raven.eval.video import draw_trajectory, project_targets, write_video

    start = time.perf_counter()
    rng = np.random.default_rng(seed)
    moved = perturber(env, rng) if perturber is not None else None
    obs = env.reset(seed=seed)
    policy.reset()
    if hasattr(policy, "generator"):  # the policy's sampling noise is seeded per episode too: reproducible rollouts
        import torch

        policy.generator = torch.Generator(device=getattr(policy, "device", "cpu")).manual_seed(seed)
    frames: list[np.ndarray] = []
    success = lifted = False
    steps = 0
    track_lift = hasattr(env, "object_lifted")
    for steps in range(1, max_steps + 1):
        action = policy.select_action(obs)
        if video_path is not None:
            camera_name = video_camera or next(iter(obs["cameras"]))
            camera = obs["cameras"][camera_name]
            chunk = getattr(policy, "last_chunk", None)
            image = camera["rgb"]
            if chunk:
                points = np.concatenate([arm["target_pos"] for arm in chunk.values()], axis=0)
                pixels, visible = project_targets(points, camera)
                image = draw_trajectory(image, pixels, visible, scale=4)
            else:
                image = np.repeat(np.repeat(image, 4, 0), 4, 1)
            frames.append(image)
        # render only what the policy will read (2 of every 8 steps), or every frame for a video
        render = video_path is not None or not hasattr(policy, "needs_frames") or policy.needs_frames()
        obs, _, _, info = env.step(action, render=render)
        lifted = lifted or (track_lift and env.object_lifted())
        if info.get("success", False):
            success = True
            break
    video = None
    if video_path is not None and frames:
        video = str(write_video(frames, video_path))
    extra: dict[str, Any] = {}
    if moved is not None:
        yaw, pitch = moved
        extra["viewpoint"] = {"yaw_deg": float(np.rad2deg(yaw)), "pitch_deg": float(np.rad2deg(pitch))}
    goal = env.object_goal_offset() if hasattr(env, "object_goal_offset") else None
    if goal is not None:  # where the object ended, seen from its goal: how far a failed placing missed
        extra["object_to_goal"] = goal
    sim = getattr(env, "sim", None)
    if sim is not None and hasattr(sim, "get_state"):  # a digest of the whole final state: reproducibility checks
        import hashlib

        state = np.ascontiguousarray(np.asarray(sim.get_state().flatten(), dtype=np.float64))
        extra["final_state_sha256"] = hashlib.sha256(state.tobytes()).hexdigest()
    return EpisodeResult(seed=seed, success=success, steps=steps, seconds=time.perf_counter() - start, video=video,
                         lifted=lifted or success, extra=extra)


def _viewpoint_perturber() -> Callable[[Any, np.random.Generator], None]:
    from raven.sim.viewpoint import agentview_perturber

    state: dict[str, Any] = {}

    def perturb(env: Any, rng: np.random.Generator) -> tuple[float, float]:
        if "p" not in state:
            state["p"] = agentview_perturber(env)
        return state["p"].perturb(env.sim, rng)

    return perturb


def _worker(settings: EvalSettings, indices: list[int], results: Any) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    env = None
    try:  # any error, while starting too, goes to the parent with its message and traceback
        import torch

        torch.set_num_threads(1)
        loader = _resolve(settings.policy_loader)
        if settings.overrides:
            policy = loader(settings.checkpoint, device=settings.device, overrides=tuple(settings.overrides))
        else:
            policy = loader(settings.checkpoint, device=settings.device)
        cameras = settings.cameras or policy_cameras(policy)
        make_env = _resolve(settings.env_factory)
        world_rng = np.random.default_rng(settings.base_seed + indices[0] if indices else 0)

        def build_env() -> tuple[Any, Any]:
            built = make_env(settings, cameras)
            if settings.world_frame:
                from raven.sim.world_frame import WorldFrameWrapper

                built = WorldFrameWrapper(built, rng=world_rng)  # one stream of world frames per worker
            return built, (_viewpoint_perturber() if settings.viewpoint else None)

        env, perturber = build_env()
        max_steps = settings.max_steps or env.horizon
        for i in indices:
            video_path = None
            if i < settings.videos and settings.video_dir:
                video_path = Path(settings.video_dir) / f"episode_{i:03d}_seed{settings.base_seed + i}.mp4"
            def rebuild() -> None:
                # A broken render context: the seeded episode runs again in a rebuilt environment (the same
                # scene and policy noise; in a moved world frame, the worker's next frame of its stream).
                nonlocal env, perturber
                env.close()
                env = None  # closed: if the rebuild fails, `finally` has nothing left to close
                env, perturber = build_env()

            result, attempt = run_with_render_retries(
                lambda attempt: run_episode(env, policy, settings.base_seed + i, max_steps, video_path=video_path,
                                            perturber=perturber),
                rebuild, settings.render_retries, episode=f"seed {settings.base_seed + i} (episode {i})")
            if attempt:
                result.extra["render_retries"] = attempt
            results.put(("ok", i, asdict(result)))
    except BaseException as exc:  # report, then let the parent fail loudly
        from raven.cli import EXPECTED_ERRORS

        results.put(("error", -1, {"type": type(exc).__name__, "message": str(exc), "traceback": traceback.format_exc(),
                                   "user_error": isinstance(exc, EXPECTED_ERRORS)}))
        raise SystemExit(1) from None  # the parent raises it (no second traceback from the child)
    finally:
        if env is not None:
            env.close()


def _worker_error(payload: dict[str, Any]) -> WorkerError:
    message = f"evaluation worker failed: {payload['type']}: {payload['message']}"
    cls = WorkerUserError if payload.get("user_error") else WorkerError
    return cls(message, payload.get("traceback", ""))


def evaluate(settings: EvalSettings, progress: bool = True) -> list[EpisodeResult]:
    """Run ``settings.episodes`` seeded rollouts over ``settings.workers`` processes, in episode order."""
    from tqdm import tqdm

    if settings.episodes <= 0:
        raise ValueError(f"episodes must be positive, got {settings.episodes}")
    if settings.render_retries < 0:
        raise ValueError(f"render_retries: expected a number >= 0, got {settings.render_retries}")
    if settings.policy_loader == EvalSettings.policy_loader:  # a missing checkpoint is named here, not in a worker
        from raven.checkpoint import latest_checkpoint

        if latest_checkpoint(settings.checkpoint) is None:
            raise UserError(f"checkpoint: no checkpoint (model.safetensors + config.json) under {settings.checkpoint!r}")
    workers = max(1, min(settings.workers, settings.episodes))
    shards = [list(range(w, settings.episodes, workers)) for w in range(workers)]
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(settings, shard, results), daemon=True) for shard in shards]
    for p in procs:
        p.start()
    collected: dict[int, EpisodeResult] = {}
    bar = tqdm(total=settings.episodes, desc=f"eval {settings.task}", disable=not progress)
    try:
        while len(collected) < settings.episodes:
            try:
                kind, index, payload = results.get(timeout=5.0)
            except queue_lib.Empty:
                dead = [p for p in procs if not p.is_alive() and p.exitcode not in (0, None)]
                if dead:
                    try:  # the worker's own report may have arrived just before it died
                        kind, index, payload = results.get(timeout=1.0)
                    except queue_lib.Empty:
                        raise WorkerError(f"evaluation worker exited with code {dead[0].exitcode} without a report") from None
                    if kind == "error":
                        raise _worker_error(payload)
                    collected[index] = EpisodeResult(**payload)
                    bar.update(1)
                continue
            if kind == "error":
                raise _worker_error(payload)
            collected[index] = EpisodeResult(**payload)
            bar.update(1)
            bar.set_postfix(success=f"{sum(r.success for r in collected.values())}/{len(collected)}")
    finally:
        bar.close()
        for p in procs:
            p.join(timeout=30)
            if p.is_alive():
                p.terminate()
    return [collected[i] for i in range(settings.episodes)]
