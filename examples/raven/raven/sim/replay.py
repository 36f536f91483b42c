"""Replaying recorded robosuite demonstrations: the environment, the recorded states, re-rendered cameras, targets.

A robomimic / MimicGen / robosuite demonstration stores the flattened MuJoCo states and the OSC commands, but no
camera parameters. Replaying it here

1. builds the robosuite environment from robomimic's ``env_args`` (:func:`make_env_from_env_args`; controller
   configs in the robosuite <= 1.4 format are converted to 1.5's composite format),
2. loads the demonstration's scene XML (``model_file``) and sets its ``states`` one by one (:func:`replay_demo`),
3. re-renders the requested cameras at the requested size and reads, at every step, their intrinsics and
   camera-to-world extrinsics (:mod:`raven.sim.cameras`, shared with the simulation wrapper: OpenCV camera frame,
   integer pixel centres with ``c = (W - 1) / 2``, ``f = 0.5 H / tan(fovy / 2)``, rows flipped to top-first),
4. reads the end-effector pose at the gripper's grip site (the frame the OSC drives, as in :mod:`raven.sim.env`)
   and the gripper joint positions,
5. turns each recorded OSC command into an **absolute end-effector target** (:func:`osc_targets_from_commands`).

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

Rotations are converted with :mod:`geotok.groups` (float64): ``exp`` is :func:`~geotok.groups.so3_exp`, the stored
quaternions are :func:`~geotok.groups.matrix_to_quat_wxyz` (``w >= 0``). robosuite is imported when an environment
is built: this module imports without it. Writing the replayed episodes to a dataset is
:mod:`raven.data.robomimic_import`'s job.
"""

from __future__ import annotations

import copy
import os
import warnings
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from geotok.groups import matrix_to_quat_wxyz, so3_exp
from raven.data.format import ActionStream, CameraStream, Episode, RobotStream

__all__ = [
    "EEF_MISMATCH_WARNING",
    "check_env_args",
    "make_env_from_env_args",
    "osc_targets_from_commands",
    "replay_demo",
]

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


def check_env_args(env_meta: Mapping[str, Any]) -> None:
    """Raise ``ValueError`` unless ``env_meta["env_name"]`` is an environment robosuite knows (checked before anything is rendered)."""
    import robosuite as suite

    if env_meta["env_name"] not in suite.ALL_ENVIRONMENTS:
        raise ValueError(f"input: environment {env_meta['env_name']!r} is not one of robosuite's {sorted(suite.ALL_ENVIRONMENTS)}")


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


# --------------------------------------------------------------------------------------
# rotations (geotok.groups, float64 at the numpy boundary)
# --------------------------------------------------------------------------------------


def _rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """float64 ``(..., 3)`` rotation vectors -> ``(..., 3, 3)`` rotation matrices."""
    return so3_exp(torch.as_tensor(w, dtype=torch.float64)).numpy()


def _matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """float64 ``(..., 3, 3)`` rotation matrices -> ``(..., 4)`` unit quaternions ``(w, x, y, z)``, ``w >= 0``."""
    return matrix_to_quat_wxyz(torch.as_tensor(R, dtype=torch.float64)).numpy()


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
