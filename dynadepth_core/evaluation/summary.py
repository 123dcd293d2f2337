"""Turn an :class:`~dynadepth_core.evaluation.runner.EvalRun` into numbers: the eval JSON contract.

Contract (issue #7; other tools read these keys, extra keys are allowed)::

    {"frames": N,
     "depth": {"median_scaled": {abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3},
               "metric": {same keys}, "scale_ratio": {"mean", "std"}},
     "ego_motion": {"fused": {rpe_trans_m, rpe_rot_deg, ate_m, nees, drift_ate_pct, drift_end_pct},
                    "vision": {...}, "imu": {...}}}

A value that cannot be computed (no ground truth of that kind, no covariance for the IMU-only
motion) is ``null`` with a ``note``; NaN never reaches the JSON.

Ego-motion per source (``fused`` = the camera + IMU EKF, ``fused_gnss`` = the GNSS-speed-aided EKF
the node publishes when GNSS velocity arrives, ``vision`` = the visual measurement it fused (tracks
translation by default), ``pose_net`` = the pose net alone, ``imu`` = IMU-only
dead reckoning, ``gnss`` = GNSS velocity + gyro dead reckoning; runner.MOTION_SOURCES): RPE over the
intervals where the source and the ground truth exist; ATE of the chained motion started at the
ground-truth first pose, SE(3) aligned without scale (``ate_alignment``), intervals the source lacks
(vision-only frames for ``imu``, filter resets) bridged with the ground-truth motion and counted in
``bridged_intervals``; NEES and 1/2/3-sigma shares (chi-square, 6 dof) of the 6-DoF relative pose.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.metrics import DEPTH_KEYS
from dynadepth_core.evaluation.pose_metrics import ate, chain_motions, nees_summary, pose_error_vectors, rpe
from dynadepth_core.evaluation.runner import MOTION_SOURCES, EvalRun
from dynadepth_core.files import json_safe, write_json_atomic

__all__ = ["MotionArrays", "motion_arrays", "summarize", "write_json_atomic"]


@dataclass
class MotionArrays:
    """Per-interval motions matched to ground truth, and chained trajectories for plots."""

    T_gt: np.ndarray  # (M, 4, 4) ground-truth T_ck_ck1 of the matched intervals
    est: dict[str, np.ndarray] = field(default_factory=dict)  # source -> (M, 4, 4), NaN where absent
    cov: dict[str, np.ndarray | None] = field(default_factory=dict)  # source -> (M, 6, 6) or None
    T_w_gt: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))  # (P, 4, 4) at the result stamps
    T_w_est: dict[str, np.ndarray] = field(default_factory=dict)  # source -> (P, 4, 4) chained
    bridged: dict[str, int] = field(default_factory=dict)
    pairs: list[tuple[int, int]] = field(default_factory=list)  # (M,) the intervals' (t0, t1) stamps [ns]


def motion_arrays(run: EvalRun) -> MotionArrays | None:
    """Match the estimator's intervals to ground-truth odometry; ``None`` without ground truth."""
    traj = run.gt_trajectory
    if len(traj) < 2 or not run.interval_stamps_ns:
        return None
    stamps = sorted(set(run.result_stamps_ns))
    t_w_c, valid = traj.camera_poses(stamps)
    stamps = [s for s, ok in zip(stamps, valid) if ok]
    t_w_c = t_w_c[valid]
    if len(stamps) < 2:
        return None
    pose_at = {s: t for s, t in zip(stamps, t_w_c)}
    idx = [i for i, (t0, t1) in enumerate(run.interval_stamps_ns) if t0 in pose_at and t1 in pose_at]
    if not idx:
        return None
    pairs = [run.interval_stamps_ns[i] for i in idx]
    t_gt = np.stack([np.linalg.inv(pose_at[t0]) @ pose_at[t1] for t0, t1 in pairs])
    out = MotionArrays(T_gt=t_gt, T_w_gt=t_w_c, pairs=list(pairs))
    by_interval = {run.interval_stamps_ns[i]: k for k, i in enumerate(idx)}
    for source in MOTION_SOURCES:
        out.est[source] = np.stack([run.motions[source][i] for i in idx])
        covs = [run.covs[source][i] for i in idx]
        nan6 = np.full((6, 6), np.nan)
        out.cov[source] = None if all(c is None for c in covs) else np.stack([nan6 if c is None else c for c in covs])
        steps, bridged = [], 0
        for a, b in itertools.pairwise(stamps):
            k = by_interval.get((a, b))
            step = out.est[source][k] if k is not None else None
            if step is None or not np.isfinite(step).all():
                step = np.linalg.inv(pose_at[a]) @ pose_at[b]
                bridged += 1
            steps.append(step)
        out.T_w_est[source] = chain_motions(np.stack(steps), t_w_c[0])
        out.bridged[source] = bridged
    return out


def _source_summary(arrays: MotionArrays, source: str) -> dict[str, Any]:
    est = arrays.est[source]
    ok = np.isfinite(est).all(axis=(1, 2))
    block: dict[str, Any] = {"rpe_trans_m": None, "rpe_rot_deg": None, "ate_m": None, "nees": None}
    if not ok.any():
        block["note"] = f"no {source} motion was produced (e.g. no IMU coverage)"
        return block
    block.update(rpe(arrays.T_gt[ok], est[ok]))
    # systematic part of the translation error per camera axis (x right, y down, z forward), % of the mean
    # step: a principal point off by a fraction of a pixel, a depth scale error, ... show here first
    mean_err = (est[ok][:, :3, 3] - arrays.T_gt[ok][:, :3, 3]).mean(axis=0)
    step_m = block.get("gt_step_m")
    block["trans_bias_pct"] = [100.0 * float(x) / step_m for x in mean_err] if step_m else None
    steps = len(arrays.T_w_gt) - 1
    block["bridged_intervals"] = arrays.bridged[source]
    if arrays.bridged[source] < steps:
        result = ate(arrays.T_w_gt, arrays.T_w_est[source], alignment="se3")
        block["ate_m"] = result["ate_m"]
        block["ate_alignment"] = result["alignment"]
        block["ate_max_m"] = result["ate_max_m"]
        block["ate_unaligned_m"] = ate(arrays.T_w_gt, arrays.T_w_est[source], alignment="none")["ate_m"]
        if len(arrays.T_w_gt) >= 3:
            sim3 = ate(arrays.T_w_gt, arrays.T_w_est[source], alignment="sim3")
            block["ate_sim3_m"], block["sim3_scale"] = sim3["ate_m"], sim3["scale"]
        # Drift as a fraction of the distance travelled (the VIO convention): the SE(3)-aligned ATE and
        # the end-point error of the trajectory anchored at the first pose, in % of the path length.
        length = float(np.linalg.norm(np.diff(arrays.T_w_gt[:, :3, 3], axis=0), axis=1).sum())
        block["path_length_m"] = length
        if length > 0:
            end = np.linalg.norm(arrays.T_w_est[source][-1, :3, 3] - arrays.T_w_gt[-1, :3, 3])
            block["drift_ate_pct"] = 100.0 * result["ate_m"] / length
            block["drift_end_pct"] = 100.0 * float(end) / length
    cov = arrays.cov[source]
    if cov is None or not np.isfinite(cov[ok]).all():
        block["note"] = f"the estimator gives no covariance for the {source} motion: NEES not computed"
    else:
        try:
            stats = nees_summary(pose_error_vectors(arrays.T_gt[ok], est[ok]), cov[ok])
        except EvaluationError as err:
            block["note"] = str(err)
        else:
            block.update(stats)
    return block


def odometry_calibration(run: EvalRun, arrays: MotionArrays) -> dict[str, Any] | None:
    """Is the published odometry pose covariance honest? Position error of the fused trajectory
    (anchored at the first frame) against the growth of ``cov_pose``'s translation block since then,
    in ``odom`` axes: mean NEES (3 dof, ideal 3) and the share of frames within 1 sigma per axis
    (ideal 0.68). ``odom`` is related to the world by the first frame: ``R_w_odom = R_w_c0 R_cb
    R_odom_b0^T`` (base_link = the IMU frame)."""
    stamps = sorted(s for s in set(run.result_stamps_ns))
    _, valid = run.gt_trajectory.camera_poses(stamps)
    stamps = [s for s, ok in zip(stamps, valid) if ok]
    if len(stamps) < 3 or any(s not in run.odometry for s in stamps) or len(arrays.T_w_gt) != len(stamps):
        return None
    T_o0, cov0 = run.odometry[stamps[0]]
    R_w_odom = arrays.T_w_gt[0][:3, :3] @ run.T_cb[:3, :3] @ T_o0[:3, :3].T
    errs, sig, nees_v = [], [], []
    # the published odometry is the GNSS-aided filter when GNSS was used (row ``fused_gnss``), else ``fused``
    source = "fused_gnss" if getattr(run, "gnss_aided", 0) > 0 and "fused_gnss" in arrays.T_w_est else "fused"
    for k in range(1, len(stamps)):
        e_w = arrays.T_w_est[source][k, :3, 3] - arrays.T_w_gt[k, :3, 3]
        cov = run.odometry[stamps[k]][1][3:, 3:] - cov0[3:, 3:]
        e_o = R_w_odom.T @ e_w
        try:
            nees_v.append(float(e_o @ np.linalg.solve(cov, e_o)))
        except np.linalg.LinAlgError:
            return None
        errs.append(e_o)
        sig.append(np.sqrt(np.clip(np.diag(cov), 1e-300, None)))
    e, sg = np.array(errs), np.array(sig)
    return {
        "source": source,
        "frames": len(errs),
        "position_nees_mean": float(np.mean(nees_v)),
        "within_1sigma_per_axis": [float(v) for v in np.mean(np.abs(e) <= sg, axis=0)],
        "final_error_m": float(np.linalg.norm(e[-1])),
        "final_sigma_m": float(np.sqrt((sg[-1] ** 2).sum())),
    }


def translation_uncertainty(arrays_est: np.ndarray, cov: np.ndarray | None) -> dict[str, Any] | None:
    """Paper Table 5: per-axis mean |t| [m] and mean variance [m^2] of the translation predictions."""
    ok = np.isfinite(arrays_est).all(axis=(1, 2))
    if cov is None or not ok.any():
        return None
    trans = arrays_est[ok, :3, 3]
    var = np.diagonal(cov[ok], axis1=-2, axis2=-1)[:, 3:6]
    return {
        "axes": ["x", "y", "z"],
        "mean_abs_t_m": np.abs(trans).mean(axis=0).tolist(),
        "mean_var_t_m2": var.mean(axis=0).tolist(),
        "mean_var_rot_rad2": np.diagonal(cov[ok], axis1=-2, axis2=-1)[:, :3].mean(axis=0).tolist(),
    }


def _empty_depth() -> dict[str, Any]:
    nulls = dict.fromkeys(DEPTH_KEYS)
    return {
        "median_scaled": dict(nulls),
        "metric": dict(nulls),
        "scale_ratio": {"mean": None, "std": None},
        "note": "no ground-truth depth matched the frames (no depth image / lidar topic, or stamps differ)",
    }


COMMON_SOURCES = ("fused", "vision", "pose_net", "imu")
"""The camera + IMU filter and the baselines it must beat, compared on the same intervals."""


def common_interval_rpe(arrays: MotionArrays, sources: tuple[str, ...] = COMMON_SOURCES) -> dict[str, Any] | None:
    """RPE of each of ``sources`` on the intervals where all of them have a motion.

    Each source's own block averages over the intervals it has: the IMU-only dead reckoning starts at the
    alignment (~2 s in), while the filter's row also holds the intervals published before it (vision
    only). "Better than each sensor alone" is a comparison on the same intervals: this block. None when no
    interval has them all."""
    ok = np.all([np.isfinite(arrays.est[s]).all(axis=(1, 2)) for s in sources], axis=0)
    if not ok.any():
        return None
    out: dict[str, Any] = {"intervals": int(ok.sum()), "of": len(ok), "sources": list(sources)}
    for source in sources:
        stats = rpe(arrays.T_gt[ok], arrays.est[source][ok])
        out[source] = {k: stats[k] for k in ("rpe_trans_m", "rpe_trans_rmse_m", "rpe_rot_deg", "gt_step_m")}
    return out


def summarize(run: EvalRun) -> dict[str, Any]:
    """The eval JSON (contract keys first, then details)."""
    opts = run.options
    depth = run.depth.summary() if run.depth.count else _empty_depth()
    depth["gt_kind"] = run.gt_depth_kind
    arrays = motion_arrays(run)
    ego: dict[str, Any] = {}
    for source in MOTION_SOURCES:
        if arrays is None:
            ego[source] = {"rpe_trans_m": None, "rpe_rot_deg": None, "ate_m": None, "nees": None,
                           "note": "no ground-truth odometry overlapping the processed frames"}
        else:
            ego[source] = _source_summary(arrays, source)
    finite_gain = [g for g in run.gain_norm if math.isfinite(g)]
    finite_nis = [n for n in run.nis if math.isfinite(n)]
    out: dict[str, Any] = {
        "frames": run.frames,
        "depth": depth,
        "ego_motion": ego,
        "ego_motion_common": common_interval_rpe(arrays) if arrays is not None else None,
        "bag": str(opts.bag),
        "checkpoint": opts.checkpoint or "default",
        "degrade": opts.degrade,
        "degrade_seed": opts.degrade_seed,
        "inference": dict(run.inference),
        "estimator": {
            "results": len(run.result_stamps_ns),
            "intervals": len(run.interval_stamps_ns),
            "vision_only_intervals": run.vision_only,
            "resets": run.resets,
            "gain_norm_mean": float(np.mean(finite_gain)) if finite_gain else None,
            "nis_mean": float(np.mean(finite_nis)) if finite_nis else None,
            "gated_intervals": run.gated,
            "gnss_messages": run.gnss_messages,
            "gnss_aided_intervals": run.gnss_aided,
            "gnss_gated_intervals": run.gnss_gated,
            "alignment": run.alignment,
            "online_scale": run.online_scale,
            "mount_yaw": run.mount_yaw,
        },
        "odometry_covariance": odometry_calibration(run, arrays) if arrays else None,
        "translation_uncertainty": {
            source: translation_uncertainty(arrays.est[source], arrays.cov[source]) if arrays else None
            for source in ("vision", "fused")
        },
        "unmatched_gt_depth": run.unmatched_gt_depth,
        "warnings": list(run.warnings),
    }
    if run.online_scale is not None:  # steady state: only the frames after the online scale applied
        scaled = run.depth_online_scaled
        out["depth_online_scaled"] = scaled.summary() if scaled is not None and scaled.count else None
    if run.baseline_depth is not None:
        out["baseline"] = {
            "checkpoint": opts.baseline_checkpoint,
            "depth": run.baseline_depth.summary() if run.baseline_depth.count else _empty_depth(),
        }
    return json_safe(out)
