"""World-frame change: express every observation and action in a rotated and translated world frame.

If ``g`` is the pose of the simulator's world in a new world frame W' (a rigid transform W -> W'),
then an observation expressed in W' has camera extrinsics ``g @ M``, end-effector poses ``g @ P``, and the
policy's absolute targets ``T'`` come back to the simulator as ``g^-1 @ T'``. Images, intrinsics and gripper
states are unchanged. An SE(3)-equivariant policy scores the same with and without the change; a
non-equivariant one need not.

:func:`transform_observation` is this global action on an observation, the one used by the world-frame
evaluation (:class:`WorldFrameWrapper`) and by the equivariance tests of the network: on a single numpy
step (the data contract of ``DESIGN.md``) or on a batch of torch tensors with any leading dimensions
(``(B, To, ...)``, the model's input). The pose mathematics is geotok's (:class:`geotok.groups.SE3`),
in float64 for numpy inputs.
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from geotok.groups import SE3

__all__ = [
    "as_world_transform",
    "random_world_transform",
    "transform_observation",
    "transform_action",
    "WorldFrameWrapper",
]


def as_world_transform(g: Any) -> SE3:
    """``g`` as one validated :class:`~geotok.groups.SE3`: an ``SE3`` of batch shape ``()`` or a ``(4, 4)``
    rigid transform (numpy array or tensor; numpy is read as float64).

    Raises:
        ValueError: naming ``g`` if it is not one rigid transform.
    """
    if isinstance(g, SE3):
        if g.shape != ():
            raise ValueError(f"g: expected one rigid transform (SE3 of batch shape ()), got batch shape {tuple(g.shape)}")
        return g
    m = g if isinstance(g, torch.Tensor) else torch.as_tensor(np.asarray(g, dtype=np.float64))
    if m.shape != (4, 4):
        raise ValueError(f"g: expected a (4, 4) rigid transform, got shape {tuple(m.shape)}")
    try:
        return SE3.from_matrix(m)
    except ValueError as exc:
        raise ValueError(f"g: expected a (4, 4) rigid transform (rotation block in SO(3), bottom row (0, 0, 0, 1)), "
                         f"got {m.tolist()} ({exc})") from None


def random_world_transform(rng: np.random.Generator, max_translation: float = 1.0) -> np.ndarray:
    """A Haar-random rotation with a translation uniform in ``[-max_translation, max_translation]^3``, as a
    float64 ``(4, 4)`` matrix (drawn from the numpy generator, so a seed gives the same frame as always)."""
    g = np.eye(4)
    g[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    g[:3, 3] = rng.uniform(-max_translation, max_translation, size=3)
    return g


def _move_poses(g: SE3, pos: Any, quat_wxyz: Any) -> tuple[Any, Any]:
    """``g @ P`` for poses ``P`` given as positions ``(..., 3)`` and unit quaternions ``(..., 4)`` (numpy or torch)."""
    as_numpy = not isinstance(pos, torch.Tensor)
    p = torch.as_tensor(np.asarray(pos, dtype=np.float64)) if as_numpy else pos
    q = torch.as_tensor(np.asarray(quat_wxyz, dtype=np.float64)) if as_numpy else quat_wxyz
    moved = g.to(dtype=p.dtype, device=p.device) @ SE3.from_pos_quat_wxyz(p, q)
    p, q = moved.to_pos_quat_wxyz()
    return (p.numpy(), q.numpy()) if as_numpy else (p, q)


def _move_extrinsics(g: SE3, extrinsics: Any) -> Any:
    """``g @ M`` for camera-to-world matrices ``(..., 4, 4)`` (numpy or torch)."""
    if isinstance(extrinsics, torch.Tensor):
        return g.as_matrix().to(dtype=extrinsics.dtype, device=extrinsics.device) @ extrinsics
    return g.as_matrix().numpy() @ np.asarray(extrinsics, dtype=np.float64)


def transform_observation(obs: Mapping[str, Any], g: Any) -> dict[str, Any]:
    """The global action of ``g`` on an observation: the same observation expressed in the world frame ``g``.

    Camera extrinsics ``M -> g @ M``, end-effector poses ``P -> g @ P`` (``eef_pos``, ``eef_quat_wxyz``; the
    quaternion is the representative with ``w >= 0``); images, intrinsics, distortion, models and gripper
    states are unchanged.

    Args:
        obs: ``{"cameras": {name: {"extrinsics": (..., 4, 4), ...}}, "robots": {arm: {"eef_pos": (..., 3),
            "eef_quat_wxyz": (..., 4), ...}}}``: one numpy step (``DESIGN.md``) or torch tensors with leading
            dimensions (``(B, To, ...)``); other entries are copied as they are.
        g: one rigid transform, an :class:`~geotok.groups.SE3` of batch shape ``()`` or a ``(4, 4)`` matrix
            (see :func:`as_world_transform`); it acts on every leading index alike.

    Returns:
        A deep copy of ``obs`` (the input is untouched) with the moved poses, numpy where the input was numpy
        (float64), torch (dtype and device of the input) where it was torch.
    """
    g = as_world_transform(g)
    out = copy.deepcopy(dict(obs))
    for camera in out["cameras"].values():
        camera["extrinsics"] = _move_extrinsics(g, camera["extrinsics"])
    for robot in out["robots"].values():
        robot["eef_pos"], robot["eef_quat_wxyz"] = _move_poses(g, robot["eef_pos"], robot["eef_quat_wxyz"])
    return out


def transform_action(action: Mapping[str, Any], g: Any) -> dict[str, Any]:
    """An absolute end-effector action dict ``{arm: {"target_pos", "target_quat_wxyz", "gripper"}}`` moved by
    ``g`` (numpy or torch, like :func:`transform_observation`; use ``g``'s inverse to go back to the simulator)."""
    g = as_world_transform(g)
    out = copy.deepcopy(dict(action))
    for arm in out.values():
        arm["target_pos"], arm["target_quat_wxyz"] = _move_poses(g, arm["target_pos"], arm["target_quat_wxyz"])
    return out


class WorldFrameWrapper:
    """Wraps an environment with the RAVEN observation/action contract so that it lives in another world frame.

    Args:
        env: an environment with ``reset(...) -> obs`` and ``step(action) -> (obs, ...)`` using the DESIGN.md dicts.
        g: (4, 4) transform from the simulator's world to the new world frame; if None, a random one is drawn
            from ``rng`` at every reset.
        rng: random generator for the per-reset draw.
        max_translation: translation range of the random draw, in metres.

    Attributes:
        g: the current transform, a float64 ``(4, 4)`` matrix.
    """

    def __init__(
        self,
        env: Any,
        g: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        max_translation: float = 1.0,
    ) -> None:
        self.env = env
        self.fixed = None if g is None else as_world_transform(g).as_matrix().double().numpy()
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
        result = self.env.step(transform_action(action, as_world_transform(self.g).inverse()), **kwargs)
        return (transform_observation(result[0], self.g), *result[1:])

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)
