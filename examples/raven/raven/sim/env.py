"""RavenSimEnv: robosuite environments speaking the RAVEN observation / action contract.

One observation step (``DESIGN.md``, "RAVEN data contract")::

    obs = {
      "cameras": {name: {"rgb": uint8[H, W, 3], "intrinsics": float64[3, 3], "extrinsics": float64[4, 4],
                         "model": "pinhole", "distortion": None}},
      "robots": {"robot0": {"eef_pos": float64[3], "eef_quat_wxyz": float64[4], "gripper": float64[G]}},
    }
    action = {"robot0": {"target_pos": float64[3], "target_quat_wxyz": float64[4], "gripper": float64[1]}}

Images are in OpenCV orientation (row 0 at the top), intrinsics use integer pixel centres, extrinsics are
camera-to-world in the OpenCV camera frame and are read at every step (wrist cameras move). The end-effector pose is
the pose of the gripper's ``grip_site``: the point and frame the OSC controller drives (robosuite's
``robot0_eef_quat`` observation is the hand *body* orientation instead; it is not used here). ``gripper`` is the
gripper's joint positions (robosuite's ``gripper_qpos``).

Actions are absolute end-effector targets in the world frame, converted at every step to robosuite's OSC_POSE
command. Two modes:

``"delta"`` (default)
    robosuite's default controller (``input_type="delta"``, base frame, goal from the achieved pose). The offset from
    the current pose to the target is expressed in the controller's base frame (read from the sim: the arm's
    ``*_center`` site, so rotated bases are handled), divided by the controller's per-step limits (0.05 m, 0.5 rad),
    and scaled down *uniformly* when a component exceeds 1 (keeping the direction of motion, unlike robosuite's
    per-component clipping). Far targets are therefore approached at a bounded speed of 1 m/s and 10 rad/s.
``"absolute"``
    robosuite's OSC with ``input_type="absolute"``: the target, expressed in the base frame, is the controller goal.
    No rate limit: far targets produce large torques.

Rendering can be switched off (``render=False``) for fast expert development: observations then carry the camera
parameters but no ``"rgb"``. A rendering environment can also skip the frames of single steps
(``step(action, render=False)``): closed-loop evaluation renders only the observations a policy will read
(:meth:`raven.policy.RavenPolicy.needs_frames`). Corrupted frames (pure noise, seen rarely with EGL on Mesa) are detected and re-rendered
(:func:`raven.sim.cameras.render_rgb`).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from geotok.groups import matrix_to_quat_wxyz, quat_wxyz_to_matrix, so3_log
from raven.sim import cameras as _cam
from raven.sim.planar import wrap, yaw_of

__all__ = ["CONTROL_MODES", "RavenSimEnv", "make"]

#: Ways of turning absolute end-effector targets into OSC commands.
CONTROL_MODES = ("delta", "absolute")

# robosuite's default OSC_POSE per-step limits for inputs in [-1, 1]
_DEFAULT_POS_LIMIT = 0.05
_DEFAULT_ROT_LIMIT = 0.5


def _f64(x: Any) -> torch.Tensor:
    """A numpy value as a float64 tensor: the simulator speaks numpy, geotok's rotation conversions run on tensors."""
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def _as_vector(value: Any, size: int, name: str) -> np.ndarray:
    if value is None:
        raise ValueError(f"{name} is missing: expected {size} numbers")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be {size} numbers, got {type(value).__name__}") from exc
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def _ensure_mujoco_gl() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


class _Arm:
    """Bookkeeping for one controlled arm: its robot, arm side, sites and joint indexes in the sim."""

    def __init__(self, env: Any, robot_index: int, arm: str, name: str) -> None:
        robot = env.robots[robot_index]
        self.name = name
        self.robot = robot
        self.robot_index = robot_index
        self.arm = arm
        sim = env.sim
        self.eef_site_id = int(robot.eef_site_id[arm])
        controller = robot.composite_controller.part_controllers[arm]
        self.controller = controller
        self.base_site_id = int(sim.model.site_name2id(f"{controller.naming_prefix}{controller.part_name}_center"))
        self.gripper_qpos_idx = list(robot._ref_gripper_joint_pos_indexes[arm] or [])
        self.has_gripper = f"{arm}_gripper" in robot.composite_controller.part_controllers
        out_max = np.broadcast_to(np.asarray(controller.output_max, dtype=np.float64), (6,))
        self.pos_limit = float(np.min(np.abs(out_max[:3]))) or _DEFAULT_POS_LIMIT
        self.rot_limit = float(np.min(np.abs(out_max[3:]))) or _DEFAULT_ROT_LIMIT

    def eef_pose(self, sim: Any) -> tuple[np.ndarray, np.ndarray]:
        pos = np.array(sim.data.site_xpos[self.eef_site_id], dtype=np.float64)
        rot = np.array(sim.data.site_xmat[self.eef_site_id], dtype=np.float64).reshape(3, 3)
        return pos, rot

    def base_pose(self, sim: Any) -> tuple[np.ndarray, np.ndarray]:
        pos = np.array(sim.data.site_xpos[self.base_site_id], dtype=np.float64)
        rot = np.array(sim.data.site_xmat[self.base_site_id], dtype=np.float64).reshape(3, 3)
        return pos, rot

    def gripper_qpos(self, sim: Any) -> np.ndarray:
        return np.array(sim.data.qpos[self.gripper_qpos_idx], dtype=np.float64)


class RavenSimEnv:
    """A robosuite manipulation task with the RAVEN observation and action contract.

    Args:
        task: robosuite environment name ("Lift", "Stack", "PickPlaceCan", "NutAssemblySquare", "TwoArmLift", ...).
        robots: robot name or one per arm for two-arm tasks ("Panda", "UR5e", ["Panda", "Panda"]).
        cameras: camera names to observe; ``None`` takes the task defaults of :mod:`raven.sim.tasks`.
        height: image height in pixels.
        width: image width in pixels.
        seed: seed of the first :meth:`reset` (each reset may pass its own).
        render: render RGB images; ``False`` gives observations without ``"rgb"`` (fast).
        control_mode: ``"delta"`` or ``"absolute"`` (see the module docstring).
        control_freq: control steps per second (robosuite's default 20 Hz).
        horizon: steps after which :meth:`step` reports ``done``; ``None`` takes the task default.
        fast_render: disable MuJoCo's offscreen multisampling (``model.vis.quality.offsamples = 0``) and planar
            reflections (the table's; ``mjRND_REFLECTION``), about four times as fast on a CPU renderer (Mesa
            llvmpipe: 51 -> 22 ms for two 84 x 84 frames of Stack) at the cost of aliased edges and no mirror
            image in the table top (mean change 0.5 / 255 per pixel).
        max_render_retries: re-renders of a corrupted frame before giving up.
        env_kwargs: extra keyword arguments for ``robosuite.make`` (e.g. ``env_configuration``).

    Attributes:
        env: the wrapped robosuite environment.
        robot_names: names of the controlled arms in observations and actions ("robot0", "robot1", ...).
        camera_names: observed cameras.
        corrupted_frames: how many corrupted frames were detected (and re-rendered) so far.
    """

    def __init__(
        self,
        task: str,
        robots: str | Sequence[str] = "Panda",
        cameras: Sequence[str] | None = None,
        height: int = 84,
        width: int = 84,
        seed: int | None = None,
        *,
        render: bool = True,
        control_mode: str = "delta",
        control_freq: int = 20,
        horizon: int | None = None,
        fast_render: bool = True,
        max_render_retries: int = 3,
        env_kwargs: dict[str, Any] | None = None,
    ) -> None:
        from raven.sim import tasks as _tasks

        if not isinstance(task, str):
            raise TypeError(f"task must be a str, got {type(task).__name__}")
        spec = _tasks.get_task(task)
        if control_mode not in CONTROL_MODES:
            raise ValueError(f"control_mode must be one of {CONTROL_MODES}, got {control_mode!r}")
        if isinstance(robots, str):
            robots_list = [robots] * spec.num_robots
        else:
            robots_list = list(robots)
            if not all(isinstance(r, str) for r in robots_list):
                raise TypeError(f"robots must be a str or a sequence of str, got {robots!r}")
        if len(robots_list) != spec.num_robots:
            raise ValueError(f"robots: task {task!r} needs {spec.num_robots} robot(s), got {robots_list}")
        height, width = _cam._check_size(height, width)
        if isinstance(control_freq, bool) or not isinstance(control_freq, (int, np.integer)) or control_freq <= 0:
            raise ValueError(f"control_freq must be a positive int, got {control_freq!r}")
        horizon = spec.horizon if horizon is None else horizon
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon <= 0:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if cameras is None:
            cameras = spec.cameras
        if isinstance(cameras, str):
            cameras = [cameras]
        cameras = list(cameras)
        if not all(isinstance(c, str) for c in cameras):
            raise TypeError(f"cameras must be a sequence of camera names, got {cameras!r}")
        if len(set(cameras)) != len(cameras):
            raise ValueError(f"cameras must not repeat names, got {cameras}")

        _ensure_mujoco_gl()
        import robosuite as suite
        from robosuite.controllers import load_composite_controller_config

        controller_configs = []
        for robot in robots_list:
            cfg = load_composite_controller_config(controller="BASIC", robot=robot)
            if control_mode == "absolute":
                for part in cfg["body_parts"].values():
                    if part.get("type") == "OSC_POSE":
                        part["input_type"] = "absolute"
            controller_configs.append(cfg)
        extra = dict(spec.env_kwargs)
        extra.update(env_kwargs or {})
        self.env_args: dict[str, Any] = {
            "env_name": spec.robosuite_name,
            "robots": robots_list,
            "control_freq": int(control_freq),
            "control_mode": control_mode,
            "env_kwargs": copy.deepcopy(extra),
        }
        self.env = suite.make(
            spec.robosuite_name,
            robots=robots_list if len(robots_list) > 1 else robots_list[0],
            controller_configs=controller_configs if len(controller_configs) > 1 else controller_configs[0],
            has_renderer=False,
            has_offscreen_renderer=bool(render),
            use_camera_obs=False,
            use_object_obs=True,
            control_freq=int(control_freq),
            horizon=int(horizon),
            ignore_done=True,
            hard_reset=False,
            reward_shaping=False,
            seed=seed,
            **extra,
        )
        self.task = spec.name
        self.spec = spec
        self.robots = robots_list
        self.height, self.width = height, width
        self.render_enabled = bool(render)
        self.control_mode = control_mode
        self.control_freq = int(control_freq)
        self.horizon = int(horizon)
        self.max_render_retries = int(max_render_retries)
        self.corrupted_frames = 0
        self._seed = seed
        self._steps = 0
        self._raw_render = self._render_opengl

        available = _cam.camera_names_in_model(self.env.sim)
        missing = [c for c in cameras if c not in available]
        if missing:
            raise ValueError(f"cameras {missing} are not in task {task!r} with robots {robots_list}; available: {available}")
        self.camera_names: list[str] = cameras

        self._arms: list[_Arm] = []
        for i, robot in enumerate(self.env.robots):
            for arm in robot.arms:
                name = f"robot{i}" if len(robot.arms) == 1 else f"robot{i}_{arm}"
                self._arms.append(_Arm(self.env, i, arm, name))
        self.robot_names: list[str] = [a.name for a in self._arms]

        self._fast_render = bool(fast_render)
        if self.render_enabled and fast_render:
            self._configure_fast_render()

    # ------------------------------------------------------------------ properties
    @property
    def sim(self) -> Any:
        """The robosuite ``MjSim`` (privileged state for experts and tests)."""
        return self.env.sim

    @property
    def steps(self) -> int:
        """Steps taken since the last reset."""
        return self._steps

    @property
    def camera_models(self) -> dict[str, str]:
        """Camera model per observed camera (all ``"pinhole"`` in simulation)."""
        return {name: "pinhole" for name in self.camera_names}

    # ------------------------------------------------------------------ rendering
    def _configure_fast_render(self) -> None:
        import mujoco

        self.env.sim.model.vis.quality.offsamples = 0
        if not getattr(self.env, "_raven_single_sample", False):
            # every later model (a seeded reset rebuilds it) is single-sampled before robosuite makes its render
            # context, so that context need not be made twice (each costs about 0.7 s on a CPU renderer)
            initialize_sim = self.env._initialize_sim

            def single_sampled_sim(*args: Any, **kwargs: Any) -> None:
                initialize_sim(*args, **kwargs)
                self.env.sim.model.vis.quality.offsamples = 0

            self.env._initialize_sim = single_sampled_sim
            self.env._raven_single_sample = True
        ctx = self.env.sim._render_context_offscreen
        if ctx is not None:
            if ctx.con.offSamples != 0:  # made before the model was single-sampled: make it again
                ctx.gl_ctx.make_current()
                ctx.con.free()
                ctx._set_mujoco_context_and_buffers()
            ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0

    def _render_opengl(self, camera_name: str, height: int, width: int) -> np.ndarray:
        return self.env.sim.render(camera_name=camera_name, height=height, width=width)

    def _render_checked(self, camera_name: str, height: int, width: int) -> np.ndarray:
        img = self._raw_render(camera_name, height, width)
        if _cam.is_corrupted_frame(img):
            self.corrupted_frames += 1
        return img

    def render(self, camera_name: str, height: int | None = None, width: int | None = None) -> np.ndarray:
        """Render one camera now: uint8 (H, W, 3), OpenCV orientation, corrupted frames re-rendered."""
        if not self.render_enabled:
            raise RuntimeError("render: this environment was made with render=False")
        return _cam.render_rgb(
            self.env.sim,
            camera_name,
            self.height if height is None else height,
            self.width if width is None else width,
            max_retries=self.max_render_retries,
            renderer=self._render_checked,
        )

    # ------------------------------------------------------------------ observations
    def observe(self, render: bool = True) -> dict[str, Any]:
        """The observation of the current sim state (call ``sim.forward()`` first after editing the state).

        Args:
            render: include the ``"rgb"`` frames (when the environment renders at all); ``False`` skips them.
        """
        sim = self.env.sim
        cams = _cam.camera_parameters(sim, self.camera_names, self.height, self.width)
        if self.render_enabled and render:
            for name in self.camera_names:
                cams[name]["rgb"] = self.render(name)
        robots = {}
        for arm in self._arms:
            pos, rot = arm.eef_pose(sim)
            robots[arm.name] = {
                "eef_pos": pos,
                "eef_quat_wxyz": matrix_to_quat_wxyz(_f64(rot)).numpy(),
                "gripper": arm.gripper_qpos(sim),
            }
        return {"cameras": cams, "robots": robots}

    def eef_pose(self, robot: str = "robot0") -> tuple[np.ndarray, np.ndarray]:
        """World pose ``(pos (3,), R (3, 3))`` of one arm's grip site."""
        return self._arm(robot).eef_pose(self.env.sim)

    def base_pose(self, robot: str = "robot0") -> tuple[np.ndarray, np.ndarray]:
        """World pose ``(pos (3,), R (3, 3))`` of one arm's controller base frame."""
        return self._arm(robot).base_pose(self.env.sim)

    def _arm(self, robot: str) -> _Arm:
        for arm in self._arms:
            if arm.name == robot:
                return arm
        raise ValueError(f"robot must be one of {self.robot_names}, got {robot!r}")

    # ------------------------------------------------------------------ episode control
    def reset(self, seed: int | None = None) -> dict[str, Any]:
        """Start an episode; a seed makes the initial state (object placement, robot noise) reproducible."""
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
                raise TypeError(f"seed must be an int or None, got {type(seed).__name__}")
            self._seed = int(seed)
        if self._seed is not None:
            # reseed in place: the placement samplers and robots hold references to this generator
            self.env.rng.bit_generator.state = np.random.default_rng(self._seed).bit_generator.state
            self._rebuild_model()  # object sizes drawn from the seeded generator, placements after them
        else:
            self.env.reset()
        self.env.sim.forward()
        self._steps = 0
        self._object_start_height = self._object_height()
        return self.observe()

    def _rebuild_model(self) -> None:
        """Reset with the model rebuilt, so everything robosuite draws when it builds the scene (Lift's and
        Stack's cube sizes, ...) comes from the generator just seeded: a seeded episode's initial state is a
        function of its seed alone, whatever the process ran before. Costs a new model and render context (the
        context made once: see ``_configure_fast_render``). The cameras' poses and fields of view (moved by a viewpoint perturbation before the reset) are
        kept; the arms' cached ids and controllers are looked up again."""
        model = self.env.sim.model
        cams = (model.cam_pos.copy(), model.cam_quat.copy(), model.cam_fovy.copy())
        self.env.hard_reset = True
        try:
            self.env.reset()
        finally:
            self.env.hard_reset = False
        model = self.env.sim.model
        if model.cam_pos.shape == cams[0].shape:
            model.cam_pos[:], model.cam_quat[:], model.cam_fovy[:] = cams
        self._arms = [_Arm(self.env, a.robot_index, a.arm, a.name) for a in self._arms]
        if self.render_enabled and self._fast_render:
            self._configure_fast_render()

    # ------------------------------------------------------------------ task progress
    def _object_height(self) -> float | None:
        body = self.spec.object_body(self.env) if self.spec.object_body is not None else None
        if body is None:
            return None
        return float(self.env.sim.data.body_xpos[self.env.sim.model.body_name2id(body)][2])

    def object_lifted(self, threshold: float = 0.04) -> bool:
        """Whether the task's manipulated object (:attr:`TaskSpec.object_body`) is at least ``threshold`` metres
        above its height at the last reset: the first stage of every task here (grasped and lifted), reported next
        to the success rate where full success is rare."""
        start = getattr(self, "_object_start_height", None)
        if start is None:
            return False
        height = self._object_height()
        return height is not None and height - start >= threshold

    def object_goal_offset(self) -> dict[str, Any] | None:
        """Where the task's object is, seen from its goal (:attr:`TaskSpec.goal_body`): ``{"offset_m": [x, y, z],
        "yaw_rad": a}``, the object body's position in the goal body's frame (metres) and the angle about the goal's
        z axis from the goal's x axis to the object's (wrapped to [-pi, pi)). Both are independent of the world
        frame. ``None`` for a task without a goal body. For NutAssemblySquare the nut is over the peg when ``x`` and
        ``y`` are near 0 and square with it when ``yaw_rad`` is near a multiple of pi / 2; for Stack ``z`` is the
        height of cube A's centre above cube B's."""
        if self.spec.goal_body is None or self.spec.object_body is None:
            return None
        data, model = self.env.sim.data, self.env.sim.model
        obj = model.body_name2id(self.spec.object_body(self.env))
        goal = model.body_name2id(self.spec.goal_body(self.env))
        goal_rot = np.asarray(data.body_xmat[goal], dtype=np.float64).reshape(3, 3)
        offset = goal_rot.T @ (np.asarray(data.body_xpos[obj], dtype=np.float64) - np.asarray(data.body_xpos[goal]))
        yaw = wrap(yaw_of(goal_rot.T @ np.asarray(data.body_xmat[obj], dtype=np.float64).reshape(3, 3)), 2 * np.pi)
        return {"offset_m": [round(float(v), 6) for v in offset], "yaw_rad": round(yaw, 6)}

    def command(self, action: dict[str, dict[str, Any]]) -> np.ndarray:
        """The robosuite action vector that drives every arm toward its absolute target this step."""
        if not isinstance(action, dict):
            raise TypeError(f"action must be a dict {{robot name: target dict}}, got {type(action).__name__}")
        unknown = set(action) - set(self.robot_names)
        missing = set(self.robot_names) - set(action)
        if unknown or missing:
            raise ValueError(f"action must have exactly the keys {self.robot_names}, got {sorted(action)}")
        parts = []
        for arm in self._arms:
            a = action[arm.name]
            if not isinstance(a, dict):
                raise TypeError(f"action[{arm.name!r}] must be a dict, got {type(a).__name__}")
            target_pos = _as_vector(a.get("target_pos"), 3, f"action[{arm.name!r}]['target_pos']")
            quat = _as_vector(a.get("target_quat_wxyz"), 4, f"action[{arm.name!r}]['target_quat_wxyz']")
            norm = float(np.linalg.norm(quat))
            if abs(norm - 1.0) > 1e-3:
                raise ValueError(f"action[{arm.name!r}]['target_quat_wxyz'] must be a unit quaternion, norm {norm:.4f}")
            target_rot = quat_wxyz_to_matrix(_f64(quat / norm)).numpy()
            grip = _as_vector(a.get("gripper"), 1, f"action[{arm.name!r}]['gripper']")
            arm_cmd = self._arm_command(arm, target_pos, target_rot)
            part = {arm.arm: arm_cmd}
            if arm.has_gripper:
                part[f"{arm.arm}_gripper"] = np.clip(grip, -1.0, 1.0)
            parts.append((arm.robot_index, part))
        # one action vector per robot, concatenated in robot order
        per_robot: dict[int, dict[str, np.ndarray]] = {}
        for idx, part in parts:
            per_robot.setdefault(idx, {}).update(part)
        vecs = [self.env.robots[i].create_action_vector(per_robot[i]) for i in range(len(self.env.robots))]
        return np.concatenate(vecs).astype(np.float64)

    def _arm_command(self, arm: _Arm, target_pos: np.ndarray, target_rot: np.ndarray) -> np.ndarray:
        sim = self.env.sim
        base_pos, base_rot = arm.base_pose(sim)
        if self.control_mode == "absolute":
            pos_b = base_rot.T @ (target_pos - base_pos)
            rot_b = base_rot.T @ target_rot
            return np.concatenate([pos_b, so3_log(_f64(rot_b)).numpy()])
        cur_pos, cur_rot = arm.eef_pose(sim)
        dpos = base_rot.T @ (target_pos - cur_pos) / arm.pos_limit
        r_err = base_rot.T @ target_rot @ cur_rot.T @ base_rot
        drot = so3_log(_f64(r_err)).numpy() / arm.rot_limit
        for vec in (dpos, drot):
            peak = float(np.max(np.abs(vec)))
            if peak > 1.0:
                vec /= peak
        return np.concatenate([dpos, drot])

    def step(self, action: dict[str, dict[str, Any]], render: bool = True) -> tuple[dict[str, Any], float, bool, dict[str, Any]]:
        """Drive every arm toward its absolute target for one control step.

        Args:
            action: ``{robot: {"target_pos", "target_quat_wxyz", "gripper"}}`` (world frame).
            render: render the frames of the returned observation (``False``: camera parameters only).

        Returns:
            ``(obs, reward, done, info)``: ``done`` once the task succeeds or the horizon is reached;
            ``info["success"]`` is ``env._check_success()``, ``info["steps"]`` the steps taken.
        """
        cmd = self.command(action)
        _, reward, _, _ = self.env.step(cmd)
        # sync derived quantities (site, camera and body poses) with the integrated state
        self.env.sim.forward()
        self._steps += 1
        success = self.check_success()
        obs = self.observe(render=render)
        done = success or self._steps >= self.horizon
        return obs, float(reward), bool(done), {"success": success, "steps": self._steps}

    def check_success(self) -> bool:
        """The task's success criterion (robosuite's ``_check_success``)."""
        return bool(self.env._check_success())

    def hold_action(self, gripper: float | dict[str, float] = -1.0) -> dict[str, dict[str, np.ndarray]]:
        """An action that keeps every arm at its current pose (gripper value per arm or for all)."""
        out = {}
        for arm in self._arms:
            pos, rot = arm.eef_pose(self.env.sim)
            g = gripper[arm.name] if isinstance(gripper, dict) else gripper
            out[arm.name] = {
                "target_pos": pos,
                "target_quat_wxyz": matrix_to_quat_wxyz(_f64(rot)).numpy(),
                "gripper": np.array([float(g)]),
            }
        return out

    # ------------------------------------------------------------------ states (replay)
    def get_sim_state(self) -> np.ndarray:
        """Flattened MuJoCo state (time, qpos, qvel), the ``states`` of robomimic files."""
        return np.array(self.env.sim.get_state().flatten(), dtype=np.float64)

    def set_sim_state(self, state: np.ndarray) -> dict[str, Any]:
        """Set a flattened MuJoCo state, run forward kinematics and return the observation there."""
        state = np.asarray(state, dtype=np.float64)
        if state.ndim != 1:
            raise ValueError(f"state must be a flat vector, got shape {state.shape}")
        self.env.sim.set_state_from_flattened(state)
        self.env.sim.forward()
        return self.observe()

    def close(self) -> None:
        """Release the simulation and its render context."""
        env = getattr(self, "env", None)
        if env is not None:
            try:
                env.close()
            finally:
                self.env = None

    def __enter__(self) -> RavenSimEnv:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"RavenSimEnv(task={self.task!r}, robots={self.robots}, cameras={self.camera_names}, "
            f"size={self.height}x{self.width}, control_mode={self.control_mode!r})"
        )


def make(
    task: str,
    robots: str | Sequence[str] = "Panda",
    cameras: Sequence[str] | None = None,
    height: int = 84,
    width: int = 84,
    seed: int | None = None,
    **kwargs: Any,
) -> RavenSimEnv:
    """Make a :class:`RavenSimEnv` (same arguments)."""
    return RavenSimEnv(task, robots, cameras, height, width, seed, **kwargs)
