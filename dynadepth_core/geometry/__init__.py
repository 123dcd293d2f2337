"""Geometry: SO(3)/SE(3) (:mod:`.so3`), pinhole cameras (:mod:`.camera`) and the warp (:mod:`.warp`)."""

from dynadepth_core.geometry.camera import backproject, pixel_grid, project, resize_intrinsics, scale_intrinsics
from dynadepth_core.geometry.errors import GeometryError
from dynadepth_core.geometry.so3 import (
    exp_se3_components,
    left_jacobian,
    left_jacobian_inv,
    make_transform,
    matrix_to_quat,
    quat_to_matrix,
    right_jacobian,
    right_jacobian_inv,
    skew,
    so3_exp,
    so3_exp_and_right_jacobian,
    so3_log,
    transform_compose,
    transform_inverse,
    transform_points,
    vee,
)
from dynadepth_core.geometry.warp import inverse_warp, pixel_to_grid

__all__ = [
    "GeometryError",
    "backproject",
    "exp_se3_components",
    "inverse_warp",
    "left_jacobian",
    "left_jacobian_inv",
    "make_transform",
    "matrix_to_quat",
    "pixel_grid",
    "pixel_to_grid",
    "project",
    "quat_to_matrix",
    "resize_intrinsics",
    "right_jacobian",
    "right_jacobian_inv",
    "scale_intrinsics",
    "skew",
    "so3_exp",
    "so3_exp_and_right_jacobian",
    "so3_log",
    "transform_compose",
    "transform_inverse",
    "transform_points",
    "vee",
]
