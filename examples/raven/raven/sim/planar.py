"""Angles in the table's plane: a rotation about the world z axis, the heading of a rotation, and angle wrapping.

The scripted experts turn the gripper to an object's heading and the evaluation reports how far an object ends from
its goal's heading; both use these three functions. Angles are in radians, rotations are ``(3, 3)`` numpy arrays.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rot_z", "wrap", "yaw_of"]


def rot_z(angle: float) -> np.ndarray:
    """Rotation by ``angle`` (rad) about the world z axis, (3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(R: np.ndarray) -> float:
    """Heading (rad, in ``[-pi, pi]``) of the x axis of a rotation ``R`` (3, 3), projected on the world xy plane."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def wrap(angle: float, period: float) -> float:
    """Wrap an angle into ``[-period / 2, period / 2)``: the representative of ``angle`` modulo ``period``."""
    return float((angle + period / 2.0) % period - period / 2.0)
