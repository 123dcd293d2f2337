"""Geometry: SO(3)/SE(3) (:mod:`.so3`), pinhole cameras and the differentiable warp."""

from dynadepth_core.geometry.so3 import (
    left_jacobian,
    left_jacobian_inv,
    make_transform,
    matrix_to_quat,
    quat_to_matrix,
    right_jacobian,
    right_jacobian_inv,
    skew,
    so3_exp,
    so3_log,
    transform_compose,
    transform_inverse,
    transform_points,
    vee,
)

__all__ = [
    "left_jacobian",
    "left_jacobian_inv",
    "make_transform",
    "matrix_to_quat",
    "quat_to_matrix",
    "right_jacobian",
    "right_jacobian_inv",
    "skew",
    "so3_exp",
    "so3_log",
    "transform_compose",
    "transform_inverse",
    "transform_points",
    "vee",
]
