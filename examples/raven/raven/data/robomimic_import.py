"""Convert robomimic / MimicGen HDF5 demonstrations into the RAVEN episode format.

robomimic and MimicGen files store, per demonstration ``data/demo_i``, the flattened MuJoCo
``states`` (T, 1 + nq + nv), the OSC ``actions`` (T, 7 per arm) and image/low-dim ``obs``, plus
the environment's construction arguments as JSON in ``data.attrs["env_args"]`` and the scene XML
in ``data/demo_i.attrs["model_file"]``. They store no camera parameters, so the importer

1. builds the robosuite environment from ``env_args`` (controller configs in the robosuite <= 1.4
   format are converted to 1.5's composite format),
2. loads each demonstration's scene XML (``model_file``) and replays its ``states``,
3. re-renders the requested cameras at the requested size and reads, at every step, their
   intrinsics and camera-to-world extrinsics (:mod:`raven.sim.cameras`, shared with the
   simulation wrapper: OpenCV camera frame, integer pixel centres with ``c = (W - 1) / 2``,
   ``f = 0.5 H / tan(fovy / 2)``, rows flipped to top-first),
4. reads the end-effector pose at the gripper's grip site (the frame the OSC drives, as in
   :mod:`raven.sim.env`) and the gripper joint positions,
5. turns each recorded OSC command into an **absolute end-effector target** (below),
6. writes one episode per demonstration with :class:`raven.data.DatasetWriter`.

Absolute targets. A robosuite OSC_POSE command in delta mode (``input_type="delta"``, goal update
mode "achieved") is scaled per component (``controller.scale_action``: ``[-1, 1]`` to ±0.05 m and
±0.5 rad by default) and added to the pose at the moment of the command, in the controller's
reference frame ``B`` (the arm's base site, or the world):

- ``target_pos = p_t + R_B @ dp``
- ``target_rot = R_B @ exp(dw) @ R_B^T @ R_t``

where ``(p_t, R_t)`` is the grip-site pose at step ``t``. This is exactly the goal robosuite's
controller computed from the command, so the target is what the demonstrator asked for (not where
the arm got to: the next step's pose lags behind it, most visibly in contact), and the RAVEN
simulation wrapper's "delta" mode turns the target back into the same command. Absolute-mode
commands (``input_type="absolute"``) are mapped from ``B`` to the world. Gripper commands are
copied (``-1`` open, ``+1`` closed).

robosuite is imported lazily: :mod:`raven.data` works without it.
"""

from __future__ import annotations

import copy
import json
import os
import re
import warnings
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .format import ActionStream, CameraStream, Episode, RobotStream
from .writer import DatasetMeta, DatasetWriter

__all__ = [
    "DEFAULT_CAMERAS",
    "RobomimicFile",
    "import_robomimic",
    "make_env_from_env_args",
    "osc_targets_from_commands",
]

DEFAULT_CAMERAS = ("agentview", "robot0_eye_in_hand")
#: replayed vs stored end-effector positions differing by more than this (metres) raise a warning
EEF_MISMATCH_WARNING = 0.01
# construction arguments that concern rendering/observations of the original collection, not the scene
_DROPPED_KWARGS = (
    "has_renderer",
    "has_offscreen_renderer",
    "use_camera_obs",
    "camera_names",
    "camera_heights",
    "camera_widths",
    "camera_depths",
    "camera_segmentations",
    "render_gpu_device_id",
    "renderer",
    "renderer_config",
    "ignore_done",
    "hard_reset",
)


def _ensure_mujoco_gl() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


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
# the environment
# --------------------------------------------------------------------------------------


def _convert_controller_configs(kwargs: dict[str, Any]) -> None:
    """robosuite <= 1.4 stored one arm controller dict; 1.5 wants a composite config per robot."""
    from robosuite.controllers.composite.composite_controller_factory import (
        is_part_controller_config,
        refactor_composite_controller_config,
    )

    cfg = kwargs.get("controller_configs")
    if cfg is None:
        return
    robots = kwargs.get("robots", ["Panda"])
    robots = [robots] if isinstance(robots, str) else list(robots)
    cfgs = cfg if isinstance(cfg, list) else [cfg] * len(robots)
    out = []
    for robot, c in zip(robots, cfgs):
        if isinstance(c, dict) and is_part_controller_config(c):
            c = copy.deepcopy(c)
            if "input_type" not in c:
                # robosuite <= 1.4: "control_delta" flag, commands in the world frame
                c["input_type"] = "delta" if c.pop("control_delta", True) else "absolute"
                c.setdefault("input_ref_frame", "world")
            c = refactor_composite_controller_config(c, robot, ["right", "left"])
        out.append(c)
    kwargs["controller_configs"] = out if len(out) > 1 else out[0]


def make_env_from_env_args(env_meta: Mapping[str, Any]) -> Any:
    """A robosuite environment built from robomimic's ``env_args`` for replay and offscreen rendering.

    Rendering and observation arguments of the original collection are dropped (the importer renders
    the cameras itself), ``ignore_done`` is set, and old controller configs are converted.
    """
    _ensure_mujoco_gl()
    import robosuite as suite

    kwargs = copy.deepcopy(dict(env_meta.get("env_kwargs", {})))
    for k in _DROPPED_KWARGS:
        kwargs.pop(k, None)
    kwargs.pop("env_name", None)  # some writers repeat it among the keyword arguments
    _convert_controller_configs(kwargs)
    return suite.make(
        env_meta["env_name"],
        has_renderer=False,
        has_offscreen_renderer=True,
        use_camera_obs=False,
        ignore_done=True,
        hard_reset=False,
        **kwargs,
    )


class _Arm:
    """One controlled arm of a robosuite robot: its grip site, gripper joints and controller."""

    def __init__(self, env: Any, robot_index: int, arm: str) -> None:
        robot = env.robots[robot_index]
        self.robot, self.robot_index, self.arm = robot, robot_index, arm
        self.name = f"robot{robot_index}" if len(robot.arms) == 1 else f"robot{robot_index}_{arm}"
        self.site_id = int(robot.eef_site_id[arm])
        self.gripper_idx = list(robot._ref_gripper_joint_pos_indexes[arm] or [])
        composite = robot.composite_controller
        self.controller = composite.part_controllers[arm]
        if type(self.controller).__name__ != "OperationalSpaceController":
            raise ValueError(
                f"controller_configs: arm {arm!r} of robot {robot_index} uses {type(self.controller).__name__}; "
                "only OSC_POSE / OSC_POSITION commands can be turned into end-effector targets"
            )
        self.split = dict(composite._action_split_indexes)
        self.gripper_part = f"{arm}_gripper" if f"{arm}_gripper" in self.split else None

    def eef_pose(self, sim: Any) -> tuple[np.ndarray, np.ndarray]:
        pos = np.array(sim.data.site_xpos[self.site_id], dtype=np.float64)
        rot = np.array(sim.data.site_xmat[self.site_id], dtype=np.float64).reshape(3, 3)
        return pos, rot

    def gripper_state(self, sim: Any) -> np.ndarray:
        if not self.gripper_idx:
            return np.zeros(1)
        return np.array(sim.data.qpos[self.gripper_idx], dtype=np.float64)

    def frame(self, sim: Any) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the controller's input reference frame (arm base site or world)."""
        c = self.controller
        if getattr(c, "input_ref_frame", "world") == "base":
            sid = sim.model.site_name2id(f"{c.naming_prefix}{c.part_name}_center")
            return np.array(sim.data.site_xpos[sid], dtype=np.float64), np.array(sim.data.site_xmat[sid], dtype=np.float64).reshape(3, 3)
        return np.zeros(3), np.eye(3)


def _rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(w).as_matrix()


def _matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


def osc_targets_from_commands(
    command: np.ndarray,
    eef_pos: np.ndarray,
    eef_rot: np.ndarray,
    frame_pos: np.ndarray,
    frame_rot: np.ndarray,
    *,
    input_type: str = "delta",
    scale: Callable[[np.ndarray], np.ndarray] | None = None,
    use_ori: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Absolute world targets of one OSC command (see the module docstring).

    Args:
        command: ``(6,)`` (pose) or ``(3,)`` (position-only) controller input.
        eef_pos, eef_rot: ``(3,)``, ``(3, 3)`` grip-site pose when the command was issued.
        frame_pos, frame_rot: pose of the controller's input frame ``B`` in the world.
        input_type: ``"delta"`` or ``"absolute"``.
        scale: the controller's ``scale_action`` (delta mode); default ±0.05 m / ±0.5 rad for inputs in [-1, 1].
        use_ori: ``False`` for position-only controllers (target orientation = current).

    Returns:
        ``(target_pos (3,), target_rot (3, 3))`` in the world frame.
    """
    command = np.asarray(command, dtype=np.float64)
    if command.shape not in ((6,), (3,)):
        raise ValueError(f"command: expected shape (6,) or (3,), got {command.shape}")
    if command.shape == (3,):
        use_ori = False
    if input_type == "delta":
        if scale is None:
            limits = np.array([0.05] * 3 + [0.5] * 3)[: command.shape[0]]
            scaled = np.clip(command, -1.0, 1.0) * limits
        else:
            scaled = np.asarray(scale(command), dtype=np.float64)
        scaled = np.concatenate([scaled[:3], scaled[3:6] if use_ori else np.zeros(3)])
        target_pos = eef_pos + frame_rot @ scaled[:3]
        target_rot = frame_rot @ _rotvec_to_matrix(scaled[3:6]) @ frame_rot.T @ eef_rot if use_ori else eef_rot
    elif input_type == "absolute":
        target_pos = frame_pos + frame_rot @ command[:3]
        target_rot = frame_rot @ _rotvec_to_matrix(command[3:6]) if use_ori else eef_rot
    else:
        raise ValueError(f"input_type: expected 'delta' or 'absolute', got {input_type!r}")
    return target_pos, target_rot


# --------------------------------------------------------------------------------------
# replay
# --------------------------------------------------------------------------------------


def _load_model(env: Any, model_xml: str | None, where: str = "demo") -> None:
    env.reset()
    if model_xml:
        xml = env.edit_model_xml(model_xml)
        try:
            env.reset_from_xml_string(xml)
        except Exception as exc:  # e.g. meshes of an older robosuite that no longer exist
            raise ValueError(
                f"{where}: the stored scene XML (model_file) does not load with this robosuite ({type(exc).__name__}: "
                f"{str(exc).splitlines()[0] if str(exc) else ''}); replay on the current robosuite model instead "
                "with --current-model (use_current_model=True)"
            ) from None
        env.sim.reset()


def _set_state(env: Any, state: np.ndarray, where: str) -> None:
    sim = env.sim
    expected = 1 + sim.model.nq + sim.model.nv
    if state.shape[0] != expected:
        raise ValueError(
            f"{where}: state has {state.shape[0]} values, the model expects 1 + nq + nv = {expected} "
            "(the scene XML is missing or belongs to another environment)"
        )
    sim.set_state_from_flattened(state)
    sim.forward()


def replay_demo(
    env: Any,
    demo: Mapping[str, Any],
    cameras: Sequence[str],
    height: int,
    width: int,
    *,
    where: str = "demo",
    use_current_model: bool = False,
) -> tuple[Episode, dict[str, Any]]:
    """Replay one demonstration in ``env`` and build its :class:`Episode` (metadata without source info).

    With ``use_current_model`` the demonstration's stored scene XML (``model_file``) is not loaded: the states
    are replayed on the environment's own model (for files recorded with an older robosuite whose XML names
    meshes that no longer exist; the state sizes must match).

    Returns:
        ``(episode, report)`` where ``report`` has ``success`` (the task check at the final state) and, when the
        file has ``obs/robot0_eef_pos``, ``eef_pos_max_error`` between the replayed and the stored positions.
    """
    from raven.sim import cameras as sim_cameras

    _load_model(env, None if use_current_model else demo.get("model_file"), where)
    sim = env.sim
    available = sim_cameras.camera_names_in_model(sim)
    missing = [c for c in cameras if c not in available]
    if missing:
        raise ValueError(f"cameras: {missing} are not cameras of {where}'s scene; available: {available}")
    arms = [_Arm(env, i, arm) for i, robot in enumerate(env.robots) for arm in robot.arms]
    action_dims = [int(r.action_dim) for r in env.robots]
    states, actions = demo["states"], demo["actions"]
    if actions.shape[1] != sum(action_dims):
        raise ValueError(f"{where}: actions have {actions.shape[1]} values per step, the environment expects {sum(action_dims)}")
    offsets = np.concatenate([[0], np.cumsum(action_dims)])
    T = states.shape[0]
    rgb = {c: np.empty((T, height, width, 3), np.uint8) for c in cameras}
    K = {c: np.empty((T, 3, 3)) for c in cameras}
    E = {c: np.empty((T, 4, 4)) for c in cameras}
    eef_p = {a.name: np.empty((T, 3)) for a in arms}
    eef_R = {a.name: np.empty((T, 3, 3)) for a in arms}
    grip = {a.name: [] for a in arms}
    tgt_p = {a.name: np.empty((T, 3)) for a in arms}
    tgt_R = {a.name: np.empty((T, 3, 3)) for a in arms}
    tgt_g = {a.name: np.empty((T, 1)) for a in arms}
    for t in range(T):
        _set_state(env, states[t], f"{where} step {t}")
        params = sim_cameras.camera_parameters(sim, list(cameras), height, width)
        for c in cameras:
            rgb[c][t] = sim_cameras.render_rgb(sim, c, height, width)
            K[c][t] = params[c]["intrinsics"]
            E[c][t] = params[c]["extrinsics"]
        for a in arms:
            p, R = a.eef_pose(sim)
            eef_p[a.name][t], eef_R[a.name][t] = p, R
            grip[a.name].append(a.gripper_state(sim))
            cmd = actions[t, offsets[a.robot_index] : offsets[a.robot_index + 1]]
            s, e = a.split[a.arm]
            fp, fR = a.frame(sim)
            c = a.controller
            use_ori = bool(getattr(c, "use_ori", True))
            # variable-impedance controllers put (damping, kp) before the goal: keep the trailing goal values
            goal = cmd[s:e][-(6 if use_ori else 3):]
            tgt_p[a.name][t], tgt_R[a.name][t] = osc_targets_from_commands(
                goal, p, R, fp, fR, input_type=getattr(c, "input_type", "delta"),
                scale=c.scale_action, use_ori=use_ori,
            )
            if a.gripper_part is not None:
                gs, ge = a.split[a.gripper_part]
                tgt_g[a.name][t] = np.clip(cmd[gs:ge][:1], -1.0, 1.0) if ge > gs else -1.0
            else:
                tgt_g[a.name][t] = -1.0
    report: dict[str, Any] = {"success": bool(env._check_success())}
    if "robot0_eef_pos" in demo.get("obs", {}) and "robot0" in eef_p:
        stored = demo["obs"]["robot0_eef_pos"]
        if stored.shape == eef_p["robot0"].shape:
            report["eef_pos_max_error"] = float(np.abs(stored - eef_p["robot0"]).max())
            if report["eef_pos_max_error"] > EEF_MISMATCH_WARNING:
                warnings.warn(
                    f"{where}: the replayed end-effector positions differ from the file's robot0_eef_pos by up to "
                    f"{report['eef_pos_max_error']:.3f} m: the scene was not reconstructed faithfully (a file recorded "
                    "with another robosuite/MuJoCo version?)",
                    stacklevel=2,
                )
    episode = Episode(
        cameras={c: CameraStream(rgb=rgb[c], intrinsics=K[c], extrinsics=E[c], model="pinhole") for c in cameras},
        robots={
            n: RobotStream(eef_pos=eef_p[n], eef_quat_wxyz=_matrix_to_quat_wxyz(eef_R[n]), gripper=np.stack(grip[n]))
            for n in eef_p
        },
        actions={
            n: ActionStream(target_pos=tgt_p[n], target_quat_wxyz=_matrix_to_quat_wxyz(tgt_R[n]), gripper=tgt_g[n])
            for n in tgt_p
        },
    )
    return episode, report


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
    _ensure_mujoco_gl()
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
            (:func:`replay_demo`).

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
        _check_env_builds(env_meta)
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


def _check_env_builds(env_meta: Mapping[str, Any]) -> None:
    """The environment is one robosuite knows (checked before anything is rendered)."""
    import robosuite as suite

    if env_meta["env_name"] not in suite.ALL_ENVIRONMENTS:
        raise ValueError(f"input: environment {env_meta['env_name']!r} is not one of robosuite's {sorted(suite.ALL_ENVIRONMENTS)}")


def _remove_empty_dataset(root: Path) -> None:
    """Delete a dataset directory this import created if it holds no episode (meta.json, lock, empty folders)."""
    import shutil

    from .reader import list_episode_files

    if root.is_dir() and not list_episode_files(root):
        shutil.rmtree(root, ignore_errors=True)
