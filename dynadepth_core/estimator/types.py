"""Plain records the estimator hands out: per-frame results, status flags, diagnostics counters.

Everything is numpy (float64 for poses/covariances, float32 for depth) so the ROS layer can
publish without touching torch. 6-DoF covariances are ordered ``[rotation, translation]`` as
everywhere in dynadepth_core; :func:`cov_to_ros` / :func:`vec_to_ros` reorder to the
REP 103 / ``geometry_msgs`` order ``[x, y, z, roll, pitch, yaw]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# [rot(0:3), trans(3:6)] -> [trans, rot]
_ROS_PERM = np.array([3, 4, 5, 0, 1, 2])


def cov_to_ros(cov_rot_trans: np.ndarray) -> np.ndarray:
    """Reorder a (6, 6) covariance from ``[rot, trans]`` to ROS ``[x, y, z, roll, pitch, yaw]``."""
    cov = np.asarray(cov_rot_trans, dtype=np.float64)
    if cov.shape != (6, 6):
        raise ValueError(f"cov_to_ros expects a (6, 6) covariance, got {cov.shape}")
    return cov[np.ix_(_ROS_PERM, _ROS_PERM)]


def vec_to_ros(vec_rot_trans: np.ndarray) -> np.ndarray:
    """Reorder a (6,) vector ``[rot, trans]`` (e.g. twist ``[omega, v]``) to ``[trans, rot]``."""
    vec = np.asarray(vec_rot_trans, dtype=np.float64)
    if vec.shape != (6,):
        raise ValueError(f"vec_to_ros expects a (6,) vector, got {vec.shape}")
    return vec[_ROS_PERM]


@dataclass
class EstimatorFlags:
    """Status of one result.

    vision_only: no IMU was fused for this frame (pose from the pose net alone).
    imu_timeout: the frame waited ``frame_wait_timeout_s`` (or IMU was absent) without IMU coverage.
    imu_gap: IMU existed but had a gap > ``max_imu_gap_s`` inside the interval (not fused).
    reset: the filter was (re)initialised at this frame; ``reset_reason`` says why.
    first_frame: no previous frame: depth only; relative motion is identity, twist unknown.
    flushed: processed by :meth:`Estimator.flush` (end of stream) rather than on coverage.
    bad_measurement: the pose net returned NaN/inf; a zero-information measurement was used.
    initialising: the filter waits for its visual-inertial alignment (``vg_init='alignment'``):
        the pose net alone (also ``vision_only``).
    gated: the pose-net update was rejected by the NIS gate (``nis_gate``): the IMU prior is used.
    gnss_aided: a GNSS speed update was applied to this frame's interval (``use_gnss``).
    gnss_gated: a GNSS speed was rejected by ``gnss_gate`` (an outlier for the filter).
    """

    vision_only: bool = False
    imu_timeout: bool = False
    imu_gap: bool = False
    reset: bool = False
    first_frame: bool = False
    flushed: bool = False
    bad_measurement: bool = False
    initialising: bool = False
    gated: bool = False
    gnss_aided: bool = False
    gnss_gated: bool = False
    reset_reason: str = ""


@dataclass
class EstimatorResult:
    """The estimator's output for one processed frame (camera clock stamp).

    stamp_ns: the image stamp (camera clock), int ns.
    depth: (H, W) float32 metres, NaN invalid; at the input image's resolution by default
        (``EstimatorConfig.depth_at_input_resolution``), else the network's.
    K: (3, 3) intrinsics of ``depth`` (the input K, or rescaled to the network resolution).
    T_ck_ck1: (4, 4) fused motion of the camera from the previous processed frame k to this one
        (points of this frame into the previous), float64. Identity on a first frame.
    cov_ck_ck1: (6, 6) its covariance, ``[rot, trans]``, rotation as a right perturbation
        ``R = R_hat Exp(dphi)``, translation additive in c_k.
    T_odom_base: (4, 4) pose of ``base_link`` (the IMU frame b) in ``odom`` (REP 105).
    cov_pose: (6, 6) its covariance ``[rot, trans]``: ``R = Exp(dphi) R_hat``, ``p = p_hat + dp``,
        both in ``odom`` axes (what nav_msgs/Odometry pose covariance means, after reordering).
    twist: (6,) ``[omega (rad/s), v (m/s)]`` of base_link, in base_link axes (nav_msgs twist is in
        the child frame), the mean over the last frame interval.
    cov_twist: (6, 6) its covariance, same order.
    flags: :class:`EstimatorFlags`.
    gain_norm: Frobenius norm of the EKF gain's pose block (NaN when vision-only) - a fusion health
        signal (pitfall 5 of DESIGN.md: a gain ~1e-4 means fusion does nothing).
    nis: normalised innovation squared of the pose-net measurement (chi^2, 6 dof; NaN if not fused).
    T_ck_ck1_vision: (4, 4) the visual measurement the EKF fused (the pose net's rotation; the translation
        of ``visual_translation``: the tracks', or the pose net's), for diagnostics.
    cov_ck_ck1_vision: (6, 6) its covariance ``[rot, trans]``.
    T_ck_ck1_pose_net, cov_ck_ck1_pose_net: the pose net's own estimate and covariance (the same as the
        ``vision`` pair with ``visual_translation: pose_net``): the pose-net-alone baseline.
    T_ck_ck1_imu: (4, 4) the filter's prior: the IMU propagated from the fused state (NaN-filled
        when vision-only); cov_ck_ck1_imu (6, 6) its covariance.
    T_ck_ck1_dead_reckoning, cov_ck_ck1_dead_reckoning: IMU-only strapdown dead reckoning started
        from the same initialisation and never updated by vision (a baseline; NaN before it starts).
    T_ck_ck1_vio, cov_ck_ck1_vio: camera + IMU only: the same filter without GNSS (a shadow run
        beside the GNSS-aided one while ``use_gnss``; NaN otherwise, ``T_ck_ck1`` is then camera + IMU).
    T_ck_ck1_gnss, cov_ck_ck1_gnss: GNSS dead reckoning (GNSS velocity integrated with the gyro
        attitude, heading and tilt from the initialisation; a baseline; NaN without GNSS).
    gnss_speed_nis: NIS (1 dof) of this frame's GNSS speed update (NaN without one).
    dt_s: seconds since the previous processed frame (0 on a first frame).
    depth_scale: the factor ``online_scale`` applied to this frame's depth (and its visual translation):
        the depth net's scale on this drive measured from the IMU; 1.0 while off or not yet applied.
    latency_s: wall-clock seconds from the frame entering the estimator to this result.
    timing_s: wall-clock seconds per stage: ``preprocess``, ``nets``, ``tracks`` (``visual_translation:
        tracks`` only), ``imu_ekf``, ``postprocess``.
    """

    stamp_ns: int
    depth: np.ndarray
    K: np.ndarray
    T_ck_ck1: np.ndarray
    cov_ck_ck1: np.ndarray
    T_odom_base: np.ndarray
    cov_pose: np.ndarray
    twist: np.ndarray
    cov_twist: np.ndarray
    flags: EstimatorFlags = field(default_factory=EstimatorFlags)
    gain_norm: float = float("nan")
    nis: float = float("nan")
    T_ck_ck1_vision: np.ndarray = field(default_factory=lambda: np.eye(4))
    cov_ck_ck1_vision: np.ndarray = field(default_factory=lambda: np.eye(6))
    T_ck_ck1_pose_net: np.ndarray = field(default_factory=lambda: np.eye(4))
    cov_ck_ck1_pose_net: np.ndarray = field(default_factory=lambda: np.eye(6))
    T_ck_ck1_imu: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))
    cov_ck_ck1_imu: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    T_ck_ck1_dead_reckoning: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))
    cov_ck_ck1_dead_reckoning: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    T_ck_ck1_vio: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))
    cov_ck_ck1_vio: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    T_ck_ck1_gnss: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))
    cov_ck_ck1_gnss: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    gnss_speed_nis: float = float("nan")
    dt_s: float = 0.0
    depth_scale: float = 1.0
    latency_s: float = 0.0
    timing_s: dict[str, float] = field(default_factory=dict)


@dataclass
class EstimatorStats:
    """Diagnostics counters since construction (a snapshot copy is returned by ``Estimator.stats``).

    frames_in: images handed in; frames_processed: results produced; frames_dropped: discarded
    (pending queue full, duplicate/out-of-order stamp, or cleared by a reset);
    frames_vision_only: results without IMU fusion; frames_imu_timeout: of those, by timeout.
    imu_in: IMU samples handed in; imu_rejected_nonfinite / _duplicate / _out_of_order: rejected;
    imu_overflow: dropped from the full ring buffer before use; imu_gaps: frame intervals with a
    gap > max_imu_gap_s. resets: filter resets; last_reset_reason.
    latency_last_s / latency_mean_s / latency_max_s: feed-to-result wall time;
    nets_mean_s / imu_ekf_mean_s: mean per-frame stage costs; last_gain_norm, last_nis: EKF health.
    gnss_in: GNSS velocity messages handed in; gnss_rejected: dropped (non-finite, out of order);
    gnss_updates: speed updates applied; gnss_gated: speeds rejected by ``gnss_gate``.
    pose_noise_std_scale: the online factors on the pose net's standard deviations ``[rx ry rz tx ty
    tz]`` (square roots of ``Estimator.pose_noise.factors()``; ones while warming up or when off).
    tracks_used / tracks_fallbacks: pairs whose translation came from tracks / fell back to the pose
    net (``visual_translation: tracks`` only).
    frames_nets_ahead: frames whose networks ran while they waited for IMU coverage (``Estimator.prepare``).
    depth_scale / depth_scale_estimate / depth_scale_rel_std / depth_scale_windows /
    depth_scale_windows_rejected: ``online_scale``: the factor applied to the depth now (1.0 until
    applied), the running estimate and its relative 1-sigma (NaN before the first window), windows
    used and rejected (``estimator.online_scale``).
    mount_yaw_deg / mount_yaw_std_deg / mount_yaw_updates / mount_yaw_rejected: ``nonholonomic_yaw_estimate``:
    the learned yaw of the direction of travel in base_link and its 1-sigma [deg] (NaN when off), tracked
    intervals used and gated out (``estimator.mount_yaw``).
    """

    frames_in: int = 0
    frames_processed: int = 0
    frames_dropped: int = 0
    frames_vision_only: int = 0
    frames_imu_timeout: int = 0
    imu_in: int = 0
    imu_rejected_nonfinite: int = 0
    imu_rejected_duplicate: int = 0
    imu_rejected_out_of_order: int = 0
    imu_overflow: int = 0
    imu_gaps: int = 0
    resets: int = 0
    last_reset_reason: str = ""
    latency_last_s: float = 0.0
    latency_mean_s: float = 0.0
    latency_max_s: float = 0.0
    nets_mean_s: float = 0.0
    imu_ekf_mean_s: float = 0.0
    last_gain_norm: float = float("nan")
    last_nis: float = float("nan")
    gnss_in: int = 0
    gnss_rejected: int = 0
    gnss_updates: int = 0
    gnss_gated: int = 0
    pose_noise_std_scale: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    tracks_used: int = 0
    tracks_fallbacks: int = 0
    frames_nets_ahead: int = 0
    depth_scale: float = 1.0
    depth_scale_estimate: float = float("nan")
    depth_scale_rel_std: float = float("nan")
    depth_scale_windows: int = 0
    depth_scale_windows_rejected: int = 0
    mount_yaw_deg: float = float("nan")
    mount_yaw_std_deg: float = float("nan")
    mount_yaw_updates: int = 0
    mount_yaw_rejected: int = 0

    @property
    def imu_rejected(self) -> int:
        """All rejected IMU samples (non-finite + duplicate + out of order)."""
        return self.imu_rejected_nonfinite + self.imu_rejected_duplicate + self.imu_rejected_out_of_order
