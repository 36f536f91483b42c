"""Angles in the table's plane (:mod:`raven.sim.planar`): rotation about z, the heading of a rotation, wrapping."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from raven.sim.planar import rot_z, wrap, yaw_of

angles = st.floats(-50.0, 50.0, allow_nan=False)
periods = st.sampled_from([2 * math.pi, math.pi, math.pi / 2])


@given(angles)
def test_rot_z_is_the_rotation_about_z(angle: float) -> None:
    expected = Rotation.from_rotvec([0.0, 0.0, angle]).as_matrix()
    np.testing.assert_allclose(rot_z(angle), expected, atol=1e-12)


@given(angles, periods)
def test_wrap_lands_in_the_half_open_interval_and_keeps_the_angle_modulo_the_period(angle: float, period: float) -> None:
    w = wrap(angle, period)
    assert -period / 2 <= w < period / 2
    turns = (angle - w) / period
    assert abs(turns - round(turns)) < 1e-9


def test_wrap_sends_the_upper_end_to_the_lower_end() -> None:
    assert wrap(math.pi, 2 * math.pi) == -math.pi
    assert wrap(math.pi / 4, math.pi / 2) == -math.pi / 4


@given(angles, st.floats(-1.4, 1.4), st.floats(-1.4, 1.4))
def test_yaw_of_is_the_heading_of_the_x_axis_whatever_the_tilt(angle: float, pitch: float, roll: float) -> None:
    """``rot_z(angle) @ R_y(pitch) @ R_x(roll)``: the roll keeps x, the pitch tilts it within the vertical plane
    through it, so the heading is ``angle`` for every pitch short of vertical."""
    assert abs(wrap(yaw_of(rot_z(angle)) - angle, 2 * math.pi)) < 1e-9
    R = rot_z(angle) @ Rotation.from_euler("YX", [pitch, roll]).as_matrix()
    assert abs(wrap(yaw_of(R) - angle, 2 * math.pi)) < 1e-9
