"""Scripted experts: waypoint state machines over privileged simulator state, emitting absolute EE targets.

Each expert reads object poses from ``env.sim`` (privileged state a policy never sees) and walks through phases
(pre-grasp above the object aligned with its yaw, descend, close, lift, move, place, release, retreat). In each phase
a *setpoint* moves toward the phase's goal pose at a bounded speed (linear, with rotation slerped), and the setpoint
is the action: a smooth stream of absolute end-effector targets, the same kind of action the policy produces
(``{"robot0": {"target_pos", "target_quat_wxyz", "gripper"}}``, see :class:`raven.sim.env.RavenSimEnv`).
A phase ends when the setpoint has reached its goal and the end effector is within tolerance of it (or after the
phase's step limit). Per-episode variation (speeds, heights) comes from a generator seeded with the episode seed.

Grasp orientations are built from the gripper geometry read at reset, so the experts work for any parallel gripper
(Panda, Robotiq on UR5e): the *approach axis* (the end-effector axis pointing down at reset, made exactly vertical) and
the *finger axis* (the direction along which the finger pads close, in the end-effector frame).

Experts: :class:`LiftExpert`, :class:`StackExpert`, :class:`PickPlaceCanExpert`, :class:`NutAssemblySquareExpert`,
:class:`TwoArmLiftExpert`; :func:`make_expert` picks one by task name and :func:`run_episode` rolls one out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from geotok.groups import matrix_to_quat_wxyz
from raven.sim.action_noise import ActionNoise
from raven.sim.env import RavenSimEnv
from raven.sim.planar import rot_z, wrap, yaw_of

__all__ = [
    "EXPERTS",
    "EpisodeResult",
    "Expert",
    "LiftExpert",
    "NutAssemblySquareExpert",
    "PickPlaceCanExpert",
    "StackExpert",
    "TwoArmLiftExpert",
    "make_expert",
    "run_episode",
]

OPEN, CLOSED = -1.0, 1.0
Pose = tuple[np.ndarray, np.ndarray]  # (pos (3,), R (3, 3)), world frame


@dataclass
class Phase:
    """One step of a plan.

    Attributes:
        name: label (debugging, ``Expert.phase_name``).
        goal: callable ``(expert) -> {arm: (pos, R)}`` giving the goal pose of every arm; evaluated once when the
            phase starts (``track=False``) or at every step (``track=True``).
        gripper: gripper command per arm (``{arm: -1 | +1}``) or one value for all.
        speed: setpoint speed in m per step.
        turn_speed: setpoint rotation speed in rad per step (default ``speed * 10``).
        pos_tol: position tolerance (m) of the end effector at the goal as executed: the goal itself, or, while
            the executed actions are disturbed (:attr:`Expert.disturbance`), the goal moved by the disturbance,
            the target the arm is actually tracking.
        rot_tol: rotation tolerance (rad), likewise.
        min_steps: the phase lasts at least this many steps (gripper closing, settling).
        max_steps: the phase ends after this many steps even if the tolerance is not met.
        track: re-evaluate the goal at every step.
        check: optional callable ``(expert) -> bool`` evaluated when the phase ends; ``False`` (for example the
            object was not picked up) makes the expert re-plan from the current state, at most
            ``Expert.max_retries`` times.
        until: optional callable ``(expert) -> bool`` that ends the phase instead of the reach criterion (for
            closed-loop phases whose goal moves with the scene, ``track=True``).
    """

    name: str
    goal: Callable[[Expert], dict[str, Pose]]
    gripper: float | dict[str, float] = OPEN
    speed: float = 0.015
    turn_speed: float | None = None
    pos_tol: float = 0.01
    rot_tol: float = 0.08
    min_steps: int = 0
    max_steps: int = 80
    track: bool = False
    check: Callable[[Expert], bool] | None = None
    until: Callable[[Expert], bool] | None = None


@dataclass
class _ArmInfo:
    approach_rot: np.ndarray  # (3, 3) reset orientation with its approach axis made vertical (down)
    finger_axis: np.ndarray  # (3,) finger closing direction in the end-effector frame
    yaw_range: tuple[float, float]  # allowed vertical turns from the reset orientation (rad)


class Expert:
    """Base class of the waypoint experts.

    Subclasses implement :meth:`plan`, returning the list of :class:`Phase` for the episode; helpers give grasp
    orientations and object poses. Use: ``expert = make_expert(env, seed=seed)``; ``expert.reset(seed)`` after
    ``env.reset(seed)``; then ``action = expert.act()`` before every ``env.step(action)``. Once the plan has run out
    (``expert.done``) the last setpoints are held.

    Args:
        env: the environment of one of :attr:`tasks`.
        seed: seed of the per-episode variation (``reset(seed)`` reseeds it).

    Attributes:
        disturbance: ``None``, or the disturbance of the executed actions (DART, an
            :class:`raven.sim.action_noise.ActionNoiseProcess`; anything with ``offset(arm) -> (dpos (3,),
            dR (3, 3))``, the offset of the target last executed), set by :func:`run_episode`. A phase's arrival
            check then measures the arm against its goal as executed: an arm that has settled on its disturbed
            target has arrived, as it would without the disturbance. Measured against the undisturbed goal, an arm
            disturbed by about the tolerance rarely arrives, and the expert waits at every waypoint until the
            phase's ``max_steps``: a wait whose end the recorded observations cannot show.
    """

    #: task names the expert solves
    tasks: tuple[str, ...] = ()
    #: how many times a failed phase check (a missed grasp) makes the expert start over
    max_retries: int = 2

    def __init__(self, env: RavenSimEnv, *, seed: int | None = None) -> None:
        if not isinstance(env, RavenSimEnv):
            raise TypeError(f"env must be a RavenSimEnv, got {type(env).__name__}")
        if self.tasks and env.task not in self.tasks:
            raise ValueError(f"env: {type(self).__name__} solves {self.tasks}, got task {env.task!r}")
        self.env = env
        self.rng = np.random.default_rng(seed)
        self.phases: list[Phase] = []
        self.phase_index = 0
        self.phase_steps = 0
        self.memory: dict[str, Any] = {}
        self.retries = 0
        self._last_gripper: dict[str, float] = {}
        self._goal: dict[str, Pose] = {}
        self._cmd: dict[str, Pose] = {}
        self._arms: dict[str, _ArmInfo] = {}
        self.disturbance: Any = None

    # ------------------------------------------------------------------ state helpers
    @property
    def sim(self) -> Any:
        return self.env.sim

    @property
    def done(self) -> bool:
        """Whether the plan has run to its end."""
        return self.phase_index >= len(self.phases)

    @property
    def phase_name(self) -> str:
        return self.phases[self.phase_index].name if not self.done else "done"

    def body_pose(self, body: str) -> Pose:
        """World pose of a body by name."""
        i = self.sim.model.body_name2id(body)
        return np.array(self.sim.data.body_xpos[i]), np.array(self.sim.data.body_xmat[i]).reshape(3, 3)

    def site_pos(self, site: str) -> np.ndarray:
        """World position of a site by name."""
        return np.array(self.sim.data.site_xpos[self.sim.model.site_name2id(site)])

    def eef(self, arm: str = "robot0") -> Pose:
        return self.env.eef_pose(arm)

    def command(self, arm: str = "robot0") -> Pose:
        """The current setpoint of an arm."""
        return self._cmd[arm]

    def grasp_rot(
        self,
        finger_yaw: float,
        arm: str = "robot0",
        symmetry: float = np.pi,
        avoid_yaw: float | None = None,
    ) -> np.ndarray:
        """A top-down grasp orientation whose finger axis points along ``finger_yaw`` (rad, world xy plane).

        The grasp rotates the reset orientation about the vertical so that the finger axis is aligned with
        ``finger_yaw`` modulo ``symmetry`` (pi for a two-finger grasp, pi / 2 for a cube), by the smallest angle, or,
        with ``avoid_yaw``, choosing among the aligned grasps (within the wrist's range) the one whose finger axis is
        most perpendicular to the direction ``avoid_yaw`` (keeping the fingers clear of a neighbouring object).
        """
        info = self._arms[arm]
        axis = info.approach_rot @ info.finger_axis
        current = float(np.arctan2(axis[1], axis[0]))
        turn = wrap(finger_yaw - current, symmetry)
        if avoid_yaw is not None and symmetry < np.pi - 1e-9:
            lo, hi = self.yaw_range(arm)
            options = [turn + k * symmetry for k in range(-2, 3)]
            options = [t for t in options if abs(t) <= np.pi / 2 + 1e-9 and lo <= t <= hi] or [turn]
            # finger axis direction after turning by t: current + t; prefer it perpendicular to avoid_yaw
            turn = min(options, key=lambda t: (round(abs(np.cos(current + t - avoid_yaw)), 3), abs(t)))
        return rot_z(turn) @ info.approach_rot

    def down_rot(self, arm: str = "robot0") -> np.ndarray:
        """The reset orientation with its approach axis made vertical."""
        return self._arms[arm].approach_rot

    def yaw_turned(self, rot: np.ndarray, arm: str = "robot0") -> float:
        """How far (rad, in (-pi, pi]) an orientation is turned about the vertical from the reset orientation."""
        ref = self._arms[arm].approach_rot
        return yaw_of(rot @ ref.T)

    def yaw_range(self, arm: str = "robot0", margin: float = 0.25) -> tuple[float, float]:
        """The range of vertical turns (rad, relative to the reset orientation) the wrist's last joint allows.

        Read from the last arm joint's limits and its axis (pointing down or up) at reset; ``(-inf, inf)`` when the
        last joint is not vertical or unlimited.
        """
        return self._arms[arm].yaw_range[0] + margin, self._arms[arm].yaw_range[1] - margin

    def jitter(self, scale: float) -> float:
        """A uniform random offset in ``[-scale, scale]`` (per-episode variation)."""
        return float(self.rng.uniform(-scale, scale))

    # ------------------------------------------------------------------ control
    def reset(self, seed: int | None = None) -> None:
        """Read the scene (call after ``env.reset``) and plan the episode."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._arms = {name: self._arm_info(name) for name in self.env.robot_names}
        self._cmd = {name: self.eef(name) for name in self.env.robot_names}
        self.memory = {}
        self.retries = 0
        self.phases = self.plan()
        self.phase_index = 0
        self.phase_steps = 0
        self._start_phase()

    def _next_phase(self, phase: Phase) -> None:
        if phase.check is not None and not phase.check(self) and self.retries < self.max_retries:
            # start over from the current state (the setpoints continue from where they are)
            self.retries += 1
            self.memory = {}
            self.phases = self.plan()
            self.phase_index = 0
        else:
            self.phase_index += 1
        self._start_phase()

    def _arm_info(self, arm: str) -> _ArmInfo:
        env = self.env
        _, R = env.eef_pose(arm)
        a = env._arm(arm)
        # approach axis: the end-effector axis closest to pointing down; rotate it onto -z by the smallest rotation
        k = int(np.argmin(R[2, :]))
        approach = R[:, k]
        down = np.array([0.0, 0.0, -1.0])
        axis = np.cross(approach, down)
        s, c = np.linalg.norm(axis), float(np.dot(approach, down))
        fix = np.eye(3) if s < 1e-9 else Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()
        approach_rot = fix @ R
        # finger axis from the finger pads' positions, in the end-effector frame
        gripper = a.robot.gripper[a.arm]
        pads = []
        for key in ("left_fingerpad", "right_fingerpad"):
            ids = [self.sim.model.geom_name2id(n) for n in gripper.important_geoms[key]]
            pads.append(np.mean([self.sim.data.geom_xpos[i] for i in ids], axis=0))
        finger = R.T @ (pads[0] - pads[1])
        finger[k] = 0.0
        finger /= np.linalg.norm(finger)
        # the wrist's last joint: how far it can turn the end effector about the vertical
        yaw_range = (-np.inf, np.inf)
        joint = int(a.controller.joint_index[-1])  # id of the arm's last controlled joint
        axis_z = float(self.sim.data.xaxis[joint][2])
        limited = bool(self.sim.model.jnt_limited[joint])
        if limited and abs(axis_z) > 0.9:
            lo, hi = (float(v) for v in self.sim.model.jnt_range[joint])
            q = float(self.sim.data.qpos[self.sim.model.jnt_qposadr[joint]])
            # a joint turn dq about an axis pointing up (down) turns the end effector's yaw by +dq (-dq)
            yaw_range = (lo - q, hi - q) if axis_z > 0 else (q - hi, q - lo)
        return _ArmInfo(approach_rot=approach_rot, finger_axis=finger, yaw_range=yaw_range)

    def _start_phase(self) -> None:
        self.phase_steps = 0
        if not self.done:
            self._goal = self.phases[self.phase_index].goal(self)

    def plan(self) -> list[Phase]:  # pragma: no cover - abstract
        raise NotImplementedError

    def act(self) -> dict[str, dict[str, np.ndarray]]:
        """The next action: every arm's setpoint moved one step toward the current phase's goal."""
        if self.done:
            phase = None
        else:
            phase = self.phases[self.phase_index]
            if phase.track:
                self._goal = phase.goal(self)
        action = {}
        for arm in self.env.robot_names:
            pos, rot = self._cmd[arm]
            if phase is not None and arm in self._goal:
                gpos, grot = self._goal[arm]
                pos = _step_towards(pos, gpos, phase.speed)
                turn = phase.speed * 10.0 if phase.turn_speed is None else phase.turn_speed
                rot = _slerp_towards(rot, grot, turn)
                self._cmd[arm] = (pos, rot)
            g = self._gripper_value(phase, arm)
            action[arm] = {
                "target_pos": pos.copy(),
                "target_quat_wxyz": matrix_to_quat_wxyz(torch.as_tensor(rot, dtype=torch.float64)).numpy(),
                "gripper": np.array([g]),
            }
        self._last_gripper = {arm: float(action[arm]["gripper"][0]) for arm in action}
        self._advance(phase)
        return action

    def _gripper_value(self, phase: Phase | None, arm: str) -> float:
        if phase is None:
            return self._last_gripper.get(arm, OPEN)
        g = phase.gripper
        return float(g[arm] if isinstance(g, dict) else g)

    def _advance(self, phase: Phase | None) -> None:
        if phase is None:
            return
        self.phase_steps += 1
        if self.phase_steps >= phase.max_steps:
            self._next_phase(phase)
            return
        if self.phase_steps < phase.min_steps:
            return
        if phase.until is not None:
            if phase.until(self):
                self._next_phase(phase)
            return
        for arm, (gpos, grot) in self._goal.items():
            cpos, crot = self._cmd[arm]
            if np.linalg.norm(cpos - gpos) > 1e-6 or _angle(crot, grot) > 1e-6:
                return
            gpos, grot = self._executed(arm, gpos, grot)
            pos, rot = self.eef(arm)
            if np.linalg.norm(pos - gpos) > phase.pos_tol or _angle(rot, grot) > phase.rot_tol:
                return
        self._next_phase(phase)

    def _executed(self, arm: str, pos: np.ndarray, rot: np.ndarray) -> Pose:
        """The pose ``(pos, rot)`` as the environment executes it: moved by :attr:`disturbance`'s last offset."""
        if self.disturbance is None:
            return pos, rot
        dpos, dR = self.disturbance.offset(arm)
        return pos + dpos, dR @ rot


def _angle(R1: np.ndarray, R2: np.ndarray) -> float:
    c = (np.trace(R1.T @ R2) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def _step_towards(p: np.ndarray, goal: np.ndarray, max_step: float) -> np.ndarray:
    d = goal - p
    n = float(np.linalg.norm(d))
    return goal.copy() if n <= max_step else p + d * (max_step / n)


def _slerp_towards(R: np.ndarray, goal: np.ndarray, max_angle: float) -> np.ndarray:
    ang = _angle(R, goal)
    if ang <= max_angle:
        return goal.copy()
    key = Rotation.from_matrix(np.stack([R, goal]))
    return Slerp([0.0, 1.0], key)([max_angle / ang]).as_matrix()[0]


def _hold(expert: Expert) -> dict[str, Pose]:
    return {arm: expert.command(arm) for arm in expert.env.robot_names}


def _offset(arm: str, dz: float) -> Callable[[Expert], dict[str, Pose]]:
    """Goal: the arm's current setpoint shifted vertically by dz."""

    def goal(ex: Expert) -> dict[str, Pose]:
        pos, rot = ex.command(arm)
        return {arm: (pos + np.array([0.0, 0.0, dz]), rot)}

    return goal


# ---------------------------------------------------------------------- single-arm tasks
def _pick_phases(
    ex: Expert,
    pose_fn: Callable[[], Pose],
    *,
    symmetry: float | None,
    grasp_dz: float,
    hover: float,
    lift_dz: float,
    arm: str = "robot0",
    avoid: Callable[[], np.ndarray] | None = None,
) -> list[Phase]:
    """Phases to grasp an object from above and lift it; the object's offset from the grip is remembered.

    ``avoid`` (optional) gives a world point the fingers should not reach toward (a neighbouring object): among
    the symmetric grasps, the one whose finger axis is most perpendicular to the direction of that point is used.
    The last phase checks that the object was lifted; a miss makes the expert start over.
    """
    fast = 0.018 + ex.jitter(0.004)
    rest_z = float(pose_fn()[0][2])

    def above(e: Expert) -> dict[str, Pose]:
        p, R = pose_fn()
        if symmetry is None:
            rot = e.down_rot(arm)
        else:
            away = None
            if avoid is not None:
                d = avoid() - p
                away = float(np.arctan2(d[1], d[0]))
            rot = e.grasp_rot(yaw_of(R), arm, symmetry=symmetry, avoid_yaw=away)
        return {arm: (p + [0, 0, hover], rot)}

    def lifted_ok(e: Expert) -> bool:
        return float(pose_fn()[0][2]) > rest_z + 0.5 * lift_dz

    def at(e: Expert) -> dict[str, Pose]:
        p, _ = pose_fn()
        return {arm: (p + [0, 0, grasp_dz], e.command(arm)[1])}

    def lifted(e: Expert) -> dict[str, Pose]:
        pos, rot = e.command(arm)
        return {arm: (pos + [0, 0, lift_dz], rot)}

    def remember(e: Expert) -> dict[str, Pose]:
        p, R = pose_fn()
        pos, rot = e.eef(arm)
        e.memory["held_offset"] = rot.T @ (p - pos)  # object position in the end-effector frame
        e.memory["held_rot"] = rot.T @ R  # object orientation in the end-effector frame
        return {}

    return [
        Phase("above", above, OPEN, speed=fast, pos_tol=0.01),
        Phase("descend", at, OPEN, speed=0.01, pos_tol=0.006, max_steps=40),
        Phase("close", _hold, CLOSED, min_steps=8, max_steps=8),
        Phase("lift", lifted, CLOSED, speed=0.012, pos_tol=0.02, max_steps=40),
        Phase("measure", remember, CLOSED, max_steps=1, check=lifted_ok),
    ]


def _held_eef_target(ex: Expert, obj_target: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """End-effector position that puts the held object's reference point at ``obj_target`` with grip ``rot``."""
    return obj_target - rot @ ex.memory["held_offset"]


class LiftExpert(Expert):
    """Lift: grasp the cube from above, aligned with its faces, and lift it."""

    tasks = ("Lift",)

    def plan(self) -> list[Phase]:
        cube = lambda: self.body_pose(self.env.env.cube.root_body)  # noqa: E731
        return _pick_phases(self, cube, symmetry=np.pi / 2, grasp_dz=-0.002, hover=0.08 + self.jitter(0.02),
                            lift_dz=0.15)


class StackExpert(Expert):
    """Stack: pick cube A, put it on cube B, release and retreat."""

    tasks = ("Stack",)

    def plan(self) -> list[Phase]:
        env = self.env.env
        cube_a = lambda: self.body_pose(env.cubeA.root_body)  # noqa: E731
        cube_b = lambda: self.body_pose(env.cubeB.root_body)  # noqa: E731
        half_a = float(env.cubeA.size[2])
        half_b = float(env.cubeB.size[2])
        phases = _pick_phases(self, cube_a, symmetry=np.pi / 2, grasp_dz=-0.002, hover=0.08 + self.jitter(0.02),
                              lift_dz=0.1, avoid=lambda: cube_b()[0])
        clearance = 0.05 + self.jitter(0.01)

        def over_b(ex: Expert, dz: float) -> dict[str, Pose]:
            pb, _ = cube_b()
            rot = ex.command()[1]
            target = pb + [0, 0, half_b + half_a + dz]
            return {"robot0": (_held_eef_target(ex, target, rot), rot)}

        phases += [
            Phase("over", lambda ex: over_b(ex, clearance), CLOSED, speed=0.015, pos_tol=0.01),
            Phase("lower", lambda ex: over_b(ex, 0.008), CLOSED, speed=0.006, pos_tol=0.005, max_steps=30),
            Phase("release", _hold, OPEN, min_steps=6, max_steps=6),
            Phase("retreat", _offset("robot0", 0.08), OPEN, speed=0.015, pos_tol=0.02, max_steps=30),
        ]
        return phases


class PickPlaceCanExpert(Expert):
    """PickPlaceCan: pick the can out of the left bin, carry it over its quadrant of the right bin, drop it, retreat."""

    tasks = ("PickPlaceCan",)

    def plan(self) -> list[Phase]:
        env = self.env.env
        can = env.objects[env.object_id]
        can_pose = lambda: self.body_pose(can.root_body)  # noqa: E731
        phases = _pick_phases(self, can_pose, symmetry=None, grasp_dz=0.01, hover=0.1 + self.jitter(0.02),
                              lift_dz=0.16)
        target = np.array(env.target_bin_placements[env.object_id], dtype=np.float64)
        target[:2] += [self.jitter(0.02), self.jitter(0.02)]
        carry_z = float(env.bin2_pos[2]) + 0.2 + self.jitter(0.02)
        drop_z = float(env.bin2_pos[2]) - float(can.bottom_offset[2]) + 0.03

        def over(ex: Expert, z: float) -> dict[str, Pose]:
            rot = ex.command()[1]
            return {"robot0": (_held_eef_target(ex, np.array([target[0], target[1], z]), rot), rot)}

        phases += [
            Phase("carry", lambda ex: over(ex, carry_z), CLOSED, speed=0.018, pos_tol=0.02, max_steps=60),
            Phase("lower", lambda ex: over(ex, drop_z), CLOSED, speed=0.012, pos_tol=0.01, max_steps=30),
            Phase("release", _hold, OPEN, min_steps=6, max_steps=6),
            Phase("retreat", _offset("robot0", 0.12), OPEN, speed=0.015, pos_tol=0.02, max_steps=30),
        ]
        return phases


class NutAssemblySquareExpert(Expert):
    """NutAssemblySquare: grasp the square nut by its handle, lift it, turn it square to the peg, lower it over the
    peg, release and retreat."""

    tasks = ("NutAssemblySquare",)

    def plan(self) -> list[Phase]:
        env = self.env.env
        nut = env.nuts[env.nut_id]
        handle_site = nut.important_sites["handle"]
        peg_body = "peg1" if env.nut_id == 0 else "peg2"

        def handle_pose() -> Pose:
            _, R = self.body_pose(nut.root_body)
            # grasp across the handle: the finger axis is the nut's y axis (handle along the nut's x axis)
            return self.site_pos(handle_site), R @ rot_z(np.pi / 2)

        phases = _pick_phases(self, handle_pose, symmetry=np.pi, grasp_dz=0.003, hover=0.08 + self.jitter(0.02),
                              lift_dz=0.17)
        peg_pos, _ = self.body_pose(peg_body)
        peg_top = float(peg_pos[2]) + 0.1

        def over(ex: Expert, nut_z: float, turn: bool) -> dict[str, Pose]:
            pos, rot = ex.command()
            if turn:
                _, nut_rot = ex.body_pose(nut.root_body)
                rot = rot_z(self._turn(yaw_of(nut_rot), rot)) @ rot
            target = np.array([peg_pos[0], peg_pos[1], nut_z])
            # held_offset is the nut *body* position; measure it rather than the handle site
            return {"robot0": (_held_eef_target(ex, target, rot), rot)}

        def remember_body(ex: Expert) -> dict[str, Pose]:
            p, _ = ex.body_pose(nut.root_body)
            pos, rot = ex.eef()
            ex.memory["held_offset"] = rot.T @ (p - pos)
            return {}

        low_z = float(env.table_offset[2]) + 0.015

        def held(ex: Expert) -> bool:
            # the nut is still where the grasp put it; a dropped nut makes the expert start over and pick it up again
            pos, rot = ex.eef()
            expected = pos + rot @ ex.memory["held_offset"]
            return float(np.linalg.norm(ex.body_pose(nut.root_body)[0] - expected)) < 0.03

        def nut_error() -> np.ndarray:
            return peg_pos[:2] - self.body_pose(nut.root_body)[0][:2]

        def align(ex: Expert) -> dict[str, Pose]:
            # closed loop on the nut's measured position: the grasp and the arm's tracking are not exact
            pos, rot = ex.command()
            return {"robot0": (pos + np.append(0.15 * nut_error(), 0.0), rot)}

        def lower(ex: Expert) -> dict[str, Pose]:
            pos, rot = ex.command()
            nut_z = float(ex.body_pose(nut.root_body)[0][2])
            floor = _held_eef_target(ex, np.array([0.0, 0.0, low_z]), rot)[2]
            z = max(pos[2] + (low_z - nut_z), floor)
            return {"robot0": (np.array([*(pos[:2] + 0.15 * nut_error()), z]), rot)}

        phases += [
            Phase("measure_body", remember_body, CLOSED, max_steps=1),
            # turn slowly while carrying: a fast turn swings the nut out of the grip
            Phase("over", lambda ex: over(ex, peg_top + 0.04, True), CLOSED, speed=0.015, turn_speed=0.05,
                  pos_tol=0.008, rot_tol=0.04, max_steps=80, check=held),
            Phase("align", align, CLOSED, speed=0.004, track=True, min_steps=2, max_steps=30, check=held,
                  until=lambda ex: float(np.linalg.norm(nut_error())) < 0.002),
            Phase("lower", lower, CLOSED, speed=0.008, track=True, max_steps=40,
                  until=lambda ex: float(ex.body_pose(nut.root_body)[0][2]) < low_z + 0.02 or not held(ex),
                  check=lambda ex: held(ex) or float(ex.body_pose(nut.root_body)[0][2]) < low_z + 0.02),
            Phase("release", _hold, OPEN, min_steps=6, max_steps=6),
            Phase("retreat", _offset("robot0", 0.1), OPEN, speed=0.015, pos_tol=0.02, max_steps=30),
        ]
        return phases

    def _turn(self, nut_yaw: float, rot: np.ndarray) -> float:
        """Yaw turn of the held nut that squares it with the peg (yaw 0 modulo pi / 2), keeps the handle (the
        nut's x axis) from pointing away from the robot (out of reach over the peg), and keeps the wrist within its
        joint range; the smallest such turn."""
        lo, hi = self.yaw_range()
        turned = self.yaw_turned(rot)
        base = wrap(-nut_yaw, np.pi / 2)
        best, best_cost = base, np.inf
        for k in range(-3, 4):
            delta = base + k * np.pi / 2
            handle = nut_yaw + delta
            if np.cos(handle) > 0.5 or not (lo <= turned + delta <= hi) or abs(delta) >= np.pi * 0.95:
                continue
            # strongly prefer the handle toward the robot (-x): the grip then stays well inside the reach
            cost = abs(delta) + (0.0 if np.cos(handle) < -0.5 else 2.0)
            if cost < best_cost:
                best, best_cost = delta, cost
        return float(best)


class TwoArmLiftExpert(Expert):
    """TwoArmLift: each arm grasps its handle of the pot (robot0 handle 0, robot1 handle 1) and both lift together."""

    tasks = ("TwoArmLift",)

    def plan(self) -> list[Phase]:
        env = self.env.env
        arms = self.env.robot_names
        sites = {arms[0]: env.pot.important_sites["handle0"], arms[1]: env.pot.important_sites["handle1"]}
        hover = 0.08 + self.jitter(0.02)
        lift = 0.2 + self.jitter(0.02)

        def handle(arm: str) -> Pose:
            _, R = self.body_pose(env.pot.root_body)
            # the handle bar runs along the pot's x axis: close the fingers across it, along the pot's y axis
            return self.site_pos(sites[arm]), R @ rot_z(np.pi / 2)

        def above(ex: Expert) -> dict[str, Pose]:
            out = {}
            for arm in arms:
                p, R = handle(arm)
                out[arm] = (p + [0, 0, hover], ex.grasp_rot(yaw_of(R), arm, symmetry=np.pi))
            return out

        def at(ex: Expert) -> dict[str, Pose]:
            return {arm: (handle(arm)[0] + [0, 0, -0.005], ex.command(arm)[1]) for arm in arms}

        def lifted(ex: Expert) -> dict[str, Pose]:
            return {arm: (ex.command(arm)[0] + [0, 0, lift], ex.command(arm)[1]) for arm in arms}

        return [
            Phase("above", above, OPEN, speed=0.018 + self.jitter(0.004), pos_tol=0.01),
            Phase("descend", at, OPEN, speed=0.01, pos_tol=0.006, max_steps=40),
            Phase("close", _hold, CLOSED, min_steps=10, max_steps=10),
            Phase("lift", lifted, CLOSED, speed=0.008, pos_tol=0.02, max_steps=60),
        ]


EXPERTS: dict[str, type[Expert]] = {
    "TwoArmLift": TwoArmLiftExpert,
    "Lift": LiftExpert,
    "Stack": StackExpert,
    "PickPlaceCan": PickPlaceCanExpert,
    "NutAssemblySquare": NutAssemblySquareExpert,
}


def make_expert(env: RavenSimEnv, *, seed: int | None = None) -> Expert:
    """The scripted expert for the environment's task."""
    if not isinstance(env, RavenSimEnv):
        raise TypeError(f"env must be a RavenSimEnv, got {type(env).__name__}")
    if env.task not in EXPERTS:
        raise ValueError(f"env: no scripted expert for task {env.task!r}; experts exist for {sorted(EXPERTS)}")
    return EXPERTS[env.task](env, seed=seed)


@dataclass
class EpisodeResult:
    """Outcome of one expert episode.

    Attributes:
        seed: the episode seed.
        success: whether the task succeeded (at any step).
        steps: steps taken.
        observations: per-step observations (``T + 1`` entries: the reset one and one after each action) if recorded.
        actions: per-step actions (``T`` entries) if recorded.
    """

    seed: int
    success: bool
    steps: int
    observations: list[dict[str, Any]] = field(default_factory=list)
    actions: list[dict[str, dict[str, np.ndarray]]] = field(default_factory=list)


def run_episode(
    env: RavenSimEnv,
    seed: int,
    *,
    max_steps: int | None = None,
    record: bool = False,
    settle_steps: int = 0,
    expert: Expert | None = None,
    on_step: Callable[[dict[str, Any], dict[str, dict[str, np.ndarray]]], None] | None = None,
    action_noise: ActionNoise | None = None,
) -> EpisodeResult:
    """Roll out the task's expert for one seeded episode.

    The episode ends ``settle_steps`` steps after the task first succeeds or after ``max_steps`` (default: the
    env's horizon); once the plan has run out, the last setpoint is held.

    Args:
        env: the environment.
        seed: episode seed (initial state and expert variation).
        max_steps: step limit.
        record: keep the observations and actions in the result.
        settle_steps: steps to keep going after the first success.
        expert: an expert to reuse (default: :func:`make_expert`).
        on_step: called as ``on_step(obs_t, action_t)`` before each action is executed (the pairs an episode
            file stores: the observation at ``t`` and the action issued after it). ``action_t`` is the expert's
            own action, also with ``action_noise``.
        action_noise: disturb the executed actions (:mod:`raven.sim.action_noise`, DART): the environment executes a
            perturbed copy of each expert action, drawn from a generator seeded by ``seed``; ``on_step`` and
            ``record`` get the expert's action. ``None`` (default) executes the expert's actions.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    max_steps = env.horizon if max_steps is None else int(max_steps)
    if max_steps <= 0:
        raise ValueError(f"max_steps must be positive, got {max_steps}")
    obs = env.reset(seed=int(seed))
    expert = make_expert(env, seed=int(seed)) if expert is None else expert
    expert.reset(seed=int(seed))
    result = EpisodeResult(seed=int(seed), success=False, steps=0)
    noise = None
    if action_noise is not None and action_noise.active:
        # its own stream (seed, 1): the expert's variation (seed) stays what it is without noise
        noise = action_noise.process(np.random.default_rng([int(seed), 1]), env.robot_names)
    expert.disturbance = noise  # the arrival checks measure the arm against its target as executed
    if record:
        result.observations.append(obs)
    after = 0
    for t in range(max_steps):
        action = expert.act()
        if on_step is not None:
            on_step(obs, action)
        obs, _, _, info = env.step(action if noise is None else noise.perturb(action))
        result.steps = t + 1
        if record:
            result.actions.append(action)
            result.observations.append(obs)
        if info["success"]:
            result.success = True
        if result.success:
            if after >= settle_steps:
                break
            after += 1
    return result
