"""Batched, typed torch functions for two-view geometry.

Conventions (see :mod:`deepfepe.geometry.epipolar` and
:mod:`deepfepe.geometry.pose` for details):

* relative pose ``(R, t)`` maps camera-1 to camera-2 coordinates,
  ``X2 = R X1 + t``; ``E = [t]x R``; ``F = K2^-T E K1^-1``;
* epipolar constraint ``x2^T F x1 = 0`` with pixel homogeneous coordinates;
* quaternions are ``(w, x, y, z)`` with ``w >= 0``; angles in degrees;
* invalid/degenerate input raises :class:`GeometryError` (a ``ValueError``).
"""

from .eight_point import hartley_normalization, weighted_eight_point
from .epipolar import (
    algebraic_residual,
    essential_from_pose,
    fundamental_from_essential,
    fundamental_from_pose,
    skew,
    symmetric_epipolar_distance,
)
from .errors import GeometryError
from .linalg import smallest_right_singular_vector
from .pose import (
    pose_errors,
    rotation_angle,
    rotation_error_deg,
    rotation_to_quaternion,
    translation_error_deg,
)

__all__ = [
    "GeometryError",
    "skew",
    "essential_from_pose",
    "fundamental_from_pose",
    "fundamental_from_essential",
    "algebraic_residual",
    "symmetric_epipolar_distance",
    "hartley_normalization",
    "weighted_eight_point",
    "smallest_right_singular_vector",
    "rotation_to_quaternion",
    "rotation_angle",
    "rotation_error_deg",
    "translation_error_deg",
    "pose_errors",
]
