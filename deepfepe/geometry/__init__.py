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
    essential_from_fundamental,
    essential_from_pose,
    fundamental_from_essential,
    fundamental_from_pose,
    sampson_distance,
    skew,
    symmetric_epipolar_distance,
)
from .errors import GeometryError
from .linalg import smallest_right_singular_vector
from .pose import (
    decompose_essential,
    quaternion_to_rotation,
    relative_pose,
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
    "essential_from_fundamental",
    "algebraic_residual",
    "sampson_distance",
    "symmetric_epipolar_distance",
    "hartley_normalization",
    "weighted_eight_point",
    "smallest_right_singular_vector",
    "decompose_essential",
    "rotation_to_quaternion",
    "quaternion_to_rotation",
    "rotation_angle",
    "rotation_error_deg",
    "translation_error_deg",
    "relative_pose",
]
