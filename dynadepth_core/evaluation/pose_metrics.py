"""Ego-motion metrics: relative pose error, absolute trajectory error and covariance consistency.

All inputs are float64 numpy arrays (torch tensors are accepted and copied). Relative motions are
``T_ck_ck1 (N, 4, 4)``: points of frame k+1 into frame k (docs/ARCHITECTURE.md); trajectories are
``T_w_ck (N, 4, 4)``, camera poses in a world frame.

* **RPE** per interval (Sturm et al., IROS 2012, with a step of one frame): the error motion
  ``E_k = inv(T_gt_ck_ck1) @ T_est_ck_ck1``; translation error ``|p(E_k)|`` in metres, rotation
  error the angle of ``R(E_k)`` in degrees.
* **ATE**: the relative motions chained from the ground-truth first pose, then compared to the
  ground-truth positions (RMSE, metres). ``alignment="se3"`` (default, the one reported as
  ``ate_m``) applies the Umeyama rigid alignment *without* scale (evo's ``align(correct_scale=
  False)``): a metric odometry must not be rescaled. ``"sim3"`` also fits a scale (the usual choice
  for up-to-scale monocular methods), ``"origin"`` only anchors the first pose, ``"none"`` nothing.
* **NEES** of the 6-DoF relative pose (Bar-Shalom, "Estimation with Applications to Tracking and
  Navigation", Sec. 5.4): ``e_k^T Sigma_k^-1 e_k`` with ``e_k = [dphi, dp]`` (order of the
  project's covariances, ``[rotation, translation]``) defined by ``R_gt = R_est Exp(dphi)``,
  ``p_gt = p_est + dp`` (the EKF's right perturbation, DESIGN.md Sec. 5). For a consistent
  estimator NEES is chi-square with 6 degrees of freedom: mean 6. "Within k sigma" counts the
  errors whose NEES lies below the 6-dof chi-square quantile of the 1-D k-sigma mass
  (68.27 %, 95.45 %, 99.73 %), i.e. 7.04, 12.85 and 20.06; a consistent covariance puts 68/95/99.7 %
  of the errors inside them. Per-axis shares (``|e_i| <= k sigma_i``) are reported as well.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import gammaincinv

from dynadepth_core.evaluation.errors import EvaluationError

__all__ = [
    "SIGMA_MASS",
    "ate",
    "chain_motions",
    "nees",
    "nees_summary",
    "pose_error_vectors",
    "relative_errors",
    "rpe",
    "sigma_thresholds",
]

SIGMA_MASS: dict[int, float] = {k: math.erf(k / math.sqrt(2.0)) for k in (1, 2, 3)}
"""Probability mass of a 1-D Gaussian within k standard deviations (0.6827, 0.9545, 0.9973)."""


def _as_transforms(x: Any, name: str) -> np.ndarray:
    arr = x.detach().cpu().numpy() if hasattr(x, "detach") else x
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise EvaluationError(f"{name} must be transforms (N, 4, 4), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise EvaluationError(f"{name} holds NaN/inf: the estimator diverged or an input is broken")
    return arr


def _inverse(t_ab: np.ndarray) -> np.ndarray:
    r_ba = np.swapaxes(t_ab[..., :3, :3], -1, -2)
    out = np.zeros_like(t_ab)
    out[..., :3, :3] = r_ba
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", r_ba, t_ab[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def _rotvec(rot: np.ndarray) -> np.ndarray:
    """Log map of rotation matrices (..., 3, 3) -> (..., 3) rad (re-orthonormalised by scipy)."""
    shape = rot.shape[:-2]
    return Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(*shape, 3)


def relative_errors(t_gt_ck_ck1: Any, t_est_ck_ck1: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per-interval RPE: translation error (N,) metres and rotation error (N,) degrees."""
    gt = _as_transforms(t_gt_ck_ck1, "T_gt_ck_ck1")
    est = _as_transforms(t_est_ck_ck1, "T_est_ck_ck1")
    if gt.shape != est.shape:
        raise EvaluationError(f"ground truth has {len(gt)} intervals but the estimate {len(est)}")
    err = _inverse(gt) @ est
    trans = np.linalg.norm(err[:, :3, 3], axis=-1)
    rot = np.degrees(np.linalg.norm(_rotvec(err[:, :3, :3]), axis=-1))
    return trans, rot


def rpe(t_gt_ck_ck1: Any, t_est_ck_ck1: Any) -> dict[str, float]:
    """RPE statistics over intervals: ``rpe_trans_m`` / ``rpe_rot_deg`` are the means; RMSE and
    median are given too, and ``gt_trans_m`` (mean ground-truth step length) for scale."""
    trans, rot = relative_errors(t_gt_ck_ck1, t_est_ck_ck1)
    gt = _as_transforms(t_gt_ck_ck1, "T_gt_ck_ck1")
    return {
        "rpe_trans_m": float(trans.mean()),
        "rpe_trans_rmse_m": float(np.sqrt(np.mean(trans**2))),
        "rpe_trans_median_m": float(np.median(trans)),
        "rpe_rot_deg": float(rot.mean()),
        "rpe_rot_rmse_deg": float(np.sqrt(np.mean(rot**2))),
        "rpe_rot_median_deg": float(np.median(rot)),
        "gt_step_m": float(np.linalg.norm(gt[:, :3, 3], axis=-1).mean()),
        "intervals": len(trans),
    }


def chain_motions(t_ck_ck1: Any, t_w_c0: Any | None = None) -> np.ndarray:
    """Chain relative motions (N, 4, 4) into poses ``T_w_ck`` (N+1, 4, 4) from ``T_w_c0`` (default I)."""
    rel = _as_transforms(t_ck_ck1, "T_ck_ck1")
    start = np.eye(4) if t_w_c0 is None else _as_transforms(t_w_c0, "T_w_c0")[0]
    poses = [start]
    for step in rel:
        poses.append(poses[-1] @ step)
    return np.stack(poses)


def ate(t_w_gt: Any, t_w_est: Any, alignment: str = "se3") -> dict[str, Any]:
    """Absolute trajectory error (translation, m) after the given alignment (see module doc).

    t_w_gt, t_w_est: (N, 4, 4) with N >= 2, same stamps. Uses evo's Umeyama alignment; when the
    trajectory is degenerate for it (a straight line or fewer than 3 poses) the SE(3) alignment falls
    back to anchoring the first pose and says so in ``alignment``. Returns ``ate_m`` (RMSE),
    ``ate_mean_m``, ``ate_max_m``, ``alignment`` and ``scale`` (1 unless sim3).
    """
    from evo.core import geometry as evo_geometry
    from evo.core.trajectory import PosePath3D

    gt = _as_transforms(t_w_gt, "T_w_gt")
    est = _as_transforms(t_w_est, "T_w_est")
    if gt.shape != est.shape or len(gt) < 2:
        raise EvaluationError(f"ATE needs two trajectories of the same length >= 2, got {len(gt)} and {len(est)}")
    if alignment not in ("se3", "sim3", "origin", "none"):
        raise EvaluationError(f"unknown ATE alignment {alignment!r}: use se3, sim3, origin or none")
    ref = PosePath3D(poses_se3=list(gt))
    path = PosePath3D(poses_se3=list(est))
    used, scale = alignment, 1.0
    if alignment in ("se3", "sim3"):
        try:
            _, _, scale = path.align(ref, correct_scale=alignment == "sim3")
        except evo_geometry.GeometryException:
            used = "origin (umeyama degenerate)"
            path = PosePath3D(poses_se3=list(est))
            path.align_origin(ref)
    elif alignment == "origin":
        path.align_origin(ref)
    err = np.linalg.norm(path.positions_xyz - ref.positions_xyz, axis=-1)
    return {
        "ate_m": float(np.sqrt(np.mean(err**2))),
        "ate_mean_m": float(err.mean()),
        "ate_max_m": float(err.max()),
        "alignment": used,
        "scale": float(scale),
        "poses": len(err),
    }


def pose_error_vectors(t_gt_ck_ck1: Any, t_est_ck_ck1: Any) -> np.ndarray:
    """Errors (N, 6) ``[dphi, dp]`` with ``R_gt = R_est Exp(dphi)``, ``p_gt = p_est + dp``."""
    gt = _as_transforms(t_gt_ck_ck1, "T_gt_ck_ck1")
    est = _as_transforms(t_est_ck_ck1, "T_est_ck_ck1")
    if gt.shape != est.shape:
        raise EvaluationError(f"ground truth has {len(gt)} intervals but the estimate {len(est)}")
    dphi = _rotvec(np.swapaxes(est[:, :3, :3], -1, -2) @ gt[:, :3, :3])
    dp = gt[:, :3, 3] - est[:, :3, 3]
    return np.concatenate([dphi, dp], axis=-1)


def nees(errors: Any, cov: Any) -> np.ndarray:
    """Normalised estimation error squared per sample: errors (N, D), cov (N, D, D) -> (N,).

    Solved with a Cholesky factor (no explicit inverse); a covariance that is not positive
    definite raises :class:`EvaluationError`.
    """
    e = np.asarray(errors.detach().cpu().numpy() if hasattr(errors, "detach") else errors, dtype=np.float64)
    p = np.asarray(cov.detach().cpu().numpy() if hasattr(cov, "detach") else cov, dtype=np.float64)
    if e.ndim != 2 or p.shape != (*e.shape, e.shape[1]):
        raise EvaluationError(f"NEES needs errors (N, D) and covariances (N, D, D), got {e.shape} and {p.shape}")
    try:
        chol = np.linalg.cholesky(0.5 * (p + np.swapaxes(p, -1, -2)))
    except np.linalg.LinAlgError as err:
        raise EvaluationError("a pose covariance is not positive definite: cannot compute NEES") from err
    white = np.linalg.solve(chol, e[..., None])[..., 0]
    return np.sum(white**2, axis=-1)


def sigma_thresholds(dof: int = 6) -> dict[int, float]:
    """NEES thresholds of the 1/2/3-sigma masses for ``dof`` degrees of freedom (chi-square quantiles)."""
    # chi-square quantile via the inverse regularised gamma function (scipy.stats costs seconds to import)
    return {k: float(2.0 * gammaincinv(dof / 2.0, mass)) for k, mass in SIGMA_MASS.items()}


def nees_summary(errors: Any, cov: Any) -> dict[str, Any]:
    """Mean/median NEES and the shares within 1/2/3 sigma (chi-square, D dof) and per axis."""
    e = np.asarray(errors, dtype=np.float64)
    values = nees(e, cov)
    dof = e.shape[1]
    thresholds = sigma_thresholds(dof)
    sigma = np.sqrt(np.clip(np.diagonal(np.asarray(cov, dtype=np.float64), axis1=-2, axis2=-1), 1e-300, None))
    ratio = np.abs(e) / sigma
    return {
        "nees": float(values.mean()),
        "nees_median": float(np.median(values)),
        "dof": dof,
        "within_sigma": {f"{k}sigma": float(np.mean(values <= t)) for k, t in thresholds.items()},
        "within_sigma_expected": {f"{k}sigma": SIGMA_MASS[k] for k in thresholds},
        "chi2_thresholds": {f"{k}sigma": t for k, t in thresholds.items()},
        "within_sigma_per_axis": {f"{k}sigma": [float(v) for v in np.mean(ratio <= k, axis=0)] for k in (1, 2, 3)},
        # mean (e_i / sigma_i)^2 per axis (ideal 1): tells a stated variance that is too large (< 1)
        # from errors with heavier tails than a Gaussian (~1 while the 1-sigma share exceeds 0.683)
        "nees_per_axis": [float(v) for v in np.mean(ratio**2, axis=0)],
        "samples": len(values),
    }
