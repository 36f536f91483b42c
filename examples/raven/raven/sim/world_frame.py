"""World-frame change: express every observation and action in a rotated and translated world frame.

If ``g`` is the pose of the simulator's world in a new world frame W' (a (4, 4) rigid transform, W -> W'),
then an observation expressed in W' has camera extrinsics ``g @ M``, end-effector poses ``g @ P``, and the
policy's absolute targets ``T'`` come back to the simulator as ``g^-1 @ T'``. Images, intrinsics and gripper
states are unchanged. An SE(3)-equivariant policy scores the same with and without the change; a
non-equivariant one need not.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from raven.sim.env import matrix_to_quat_wxyz, quat_wxyz_to_matrix

__all__ = [
    "random_world_transform",
    "transform_observation",
    "transform_action",
    "WorldFrameWrapper",
]


def _pose_from_pos_quat_wxyz(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = quat_wxyz_to_matrix(quat_wxyz)
    pose[:3, 3] = pos
    return pose


def _pos_quat_wxyz_from_pose(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return pose[:3, 3].copy(), matrix_to_quat_wxyz(pose[:3, :3])


def _check_transform(g: np.ndarray) -> np.ndarray:
    g = np.asarray(g, dtype=np.float64)
    if g.shape != (4, 4):
        raise ValueError(f"g must be a (4, 4) rigid transform, got shape {g.shape}")
    rotation = g[:3, :3]
    if not (np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-8) and np.linalg.det(rotation) > 0):
        raise ValueError("g must have an orthonormal rotation block with determinant +1")
    if not np.allclose(g[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"g must have bottom row (0, 0, 0, 1), got {g[3]}")
    return g


def random_world_transform(rng: np.random.Generator, max_translation: float = 1.0) -> np.ndarray:
    """A Haar-random rotation with a translation uniform in ``[-max_translation, max_translation]^3``."""
    g = np.eye(4)
    g[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    g[:3, 3] = rng.uniform(-max_translation, max_translation, size=3)
    return g


def transform_observation(obs: dict[str, Any], g: np.ndarray) -> dict[str, Any]:
    """The single-step observation dict (DESIGN.md) expressed in the new world frame (a deep copy)."""
    g = _check_transform(g)
    out = copy.deepcopy(obs)
    for camera in out["cameras"].values():
        camera["extrinsics"] = g @ np.asarray(camera["extrinsics"], dtype=np.float64)
    for robot in out["robots"].values():
        pose = g @ _pose_from_pos_quat_wxyz(robot["eef_pos"], robot["eef_quat_wxyz"])
        robot["eef_pos"], robot["eef_quat_wxyz"] = _pos_quat_wxyz_from_pose(pose)
    return out


def transform_action(action: dict[str, Any], g: np.ndarray) -> dict[str, Any]:
    """An absolute end-effector action dict moved by ``g`` (use ``inv(g)`` to go back to the simulator)."""
    g = _check_transform(g)
    out = copy.deepcopy(action)
    for arm in out.values():
        pose = g @ _pose_from_pos_quat_wxyz(arm["target_pos"], arm["target_quat_wxyz"])
        arm["target_pos"], arm["target_quat_wxyz"] = _pos_quat_wxyz_from_pose(pose)
    return out


class WorldFrameWrapper:
    """Wraps an environment with the RAVEN observation/action contract so that it lives in another world frame.

    Args:
        env: an environment with ``reset(...) -> obs`` and ``step(action) -> (obs, ...)`` using the DESIGN.md dicts.
        g: (4, 4) transform from the simulator's world to the new world frame; if None, a random one is drawn
            from ``rng`` at every reset.
        rng: random generator for the per-reset draw.
        max_translation: translation range of the random draw, in metres.
    """

    def __init__(
        self,
        env: Any,
        g: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        max_translation: float = 1.0,
    ) -> None:
        self.env = env
        self.fixed = None if g is None else _check_transform(g)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.max_translation = max_translation
        self.g = self.fixed if self.fixed is not None else np.eye(4)

    def reset(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        """Reset the environment; a seeded reset draws its world frame from the seed (its own stream), so the
        frame of episode ``seed`` does not depend on which episodes the process ran before."""
        if self.fixed is None:
            seed = kwargs.get("seed", args[0] if args else None)
            rng = self.rng if seed is None else np.random.default_rng([int(seed), 0x57F])
            self.g = random_world_transform(rng, self.max_translation)
        return transform_observation(self.env.reset(*args, **kwargs), self.g)

    def step(self, action: dict[str, Any], **kwargs: Any) -> tuple:
        result = self.env.step(transform_action(action, np.linalg.inv(self.g)), **kwargs)
        return (transform_observation(result[0], self.g), *result[1:])

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)
