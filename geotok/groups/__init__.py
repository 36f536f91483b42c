"""SO(3)/SE(3) utilities and group representations.

* :mod:`geotok.groups.so3`: pure functions on rotation tensors (conversions, exp/log, geodesic
  angle, projection onto SO(3), Haar-random rotations, slerp, the chordal mean).
* :mod:`geotok.groups.se3`: :class:`SE3`, batched rigid transforms.
* :mod:`geotok.groups.reps`: group representations (scalars, vectors, points, Wigner-D, SO(2)).
* :mod:`geotok.groups.validation`: argument checks shared by geotok's modules.
"""

from __future__ import annotations

from geotok.groups.reps import (
    DirectSumRep,
    PointRep,
    Representation,
    ScalarRep,
    SO2Rep,
    VectorRep,
    WignerDRep,
    wigner_d,
)
from geotok.groups.se3 import SE3
from geotok.groups.so3 import (
    chordal_mean,
    euler_to_matrix,
    geodesic_angle,
    matrix_to_euler,
    matrix_to_quat_wxyz,
    matrix_to_quat_xyzw,
    matrix_to_rot6d,
    matrix_to_rotvec,
    project_to_so3,
    quat_wxyz_canonical,
    quat_wxyz_conjugate,
    quat_wxyz_multiply,
    quat_wxyz_to_matrix,
    quat_wxyz_to_rotvec,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_matrix,
    quat_xyzw_to_wxyz,
    random_quat_wxyz,
    random_rotation,
    rot6d_to_matrix,
    rotvec_to_matrix,
    rotvec_to_quat_wxyz,
    slerp,
    so3_exp,
    so3_hat,
    so3_log,
    so3_vee,
)

__all__ = [
    "SE3",
    "Representation",
    "ScalarRep",
    "VectorRep",
    "PointRep",
    "WignerDRep",
    "SO2Rep",
    "DirectSumRep",
    "wigner_d",
    "chordal_mean",
    "euler_to_matrix",
    "geodesic_angle",
    "matrix_to_euler",
    "matrix_to_quat_wxyz",
    "matrix_to_quat_xyzw",
    "matrix_to_rot6d",
    "matrix_to_rotvec",
    "project_to_so3",
    "quat_wxyz_canonical",
    "quat_wxyz_conjugate",
    "quat_wxyz_multiply",
    "quat_wxyz_to_matrix",
    "quat_wxyz_to_rotvec",
    "quat_wxyz_to_xyzw",
    "quat_xyzw_to_matrix",
    "quat_xyzw_to_wxyz",
    "random_quat_wxyz",
    "random_rotation",
    "rot6d_to_matrix",
    "rotvec_to_matrix",
    "rotvec_to_quat_wxyz",
    "slerp",
    "so3_exp",
    "so3_hat",
    "so3_log",
    "so3_vee",
]
