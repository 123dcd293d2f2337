"""KITTI raw drive -> rosbag2 bag (``dynadepth kitti2bag``), streaming and atomic.

What goes where (see docs/KITTI.md):

* ``/camera_0X/image_raw`` (rgb8) + ``/camera_0X/camera_info`` (K, P from ``P_rect_0X``, D = 0) per
  camera, frame ``camera_0X_optical_frame``, stamps from ``image_0X/timestamps.txt``.
* ``/imu/data`` from the **100 Hz extract OXTS** (``--extract``); without it the synced 10 Hz OXTS
  is used with a loud warning (DynaDepth's IMU terms need ~100 Hz). Body rates ``wx, wy, wz``, specific
  force ``ax, ay, az``, orientation from roll/pitch/yaw, REP 145 covariances from :data:`OXTS_NOISE`.
* ``/ground_truth/odom``: ``base_link`` (= ``imu_link``) in ``odom`` from the devkit's Mercator pose
  relative to the first fix, with ``vf, vl, vu`` and ``wx, wy, wz`` as the twist (child-frame axes).
* ``/gnss/velocity`` (geometry_msgs/TwistWithCovarianceStamped, frame ``enu``) from every OXTS record:
  ``twist.linear = (ve, vn, vu)`` [m/s] in East-North-Up, linear covariance ``diag(max(velacc^2, 0.01))``
  [(m/s)^2], angular unknown (zero, variance -1). A GNSS speed sensor for training (L_vg, DESIGN.md
  section 2), never ground truth.
* Images whose size differs from the calibration's ``S_rect_0X`` (downscaled copies of a drive): K and
  P are scaled to the image (one warning line per camera); a different aspect ratio is refused.
* ``/tf_static`` once (latched): base_link->imu_link, base_link->camera_0X_optical_frame (each camera
  its own chain, :mod:`.calib`), base_link->velodyne.
* ``/velodyne_points`` (PointCloud2) with ``--velodyne``.

Memory stays bounded: files are read one at a time and written immediately; the bag appears under
its final name only when complete (:class:`~dynadepth_core.data.bag_writer.BagWriter`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from dynadepth_core.data.bag_index import count_rejected_intervals
from dynadepth_core.data.bag_writer import (
    CAMERA_INFO,
    IMAGE,
    IMU,
    ODOMETRY,
    TF_MESSAGE,
    TWIST_COV,
    BagWriter,
    camera_info_msg,
    gnss_velocity_msg,
    image_msg,
    imu_msg,
    odometry_msg,
    tf_static_msg,
)
from dynadepth_core.data.converter_summary import ConverterSummary
from dynadepth_core.data.kitti import oxts
from dynadepth_core.data.kitti.calib import CameraCalib, KittiCalib, load_calib
from dynadepth_core.data.kitti.errors import KittiError
from dynadepth_core.data.kitti.timestamps import read_timestamps
from dynadepth_core.data.kitti.velodyne import POINT_CLOUD2, point_cloud2_msg, read_scan
from dynadepth_core.data.schema import DEFAULT_FRAMES, DEFAULT_TOPICS
from dynadepth_core.geometry.so3 import matrix_to_quat
from dynadepth_core.geometry.undistort import scale_intrinsic_rows
from dynadepth_core.imu.types import ImuNoise
from dynadepth_core.progress import progress_bar

LOG = logging.getLogger("dynadepth.kitti2bag")

# REP 145 covariances of the OXTS RT3003 records, from the noise model of config/imu_oxts_rt3003.yaml
# (continuous densities; a 100 Hz sample has variance density^2 * 100) and the datasheet's attitude
# accuracy (roll/pitch 0.03 deg, heading 0.1 deg, 1 sigma).
OXTS_NOISE = ImuNoise(gyro_noise=3.1623e-4, accel_noise=1.0e-1, gyro_bias_rw=3.1623e-4, accel_bias_rw=3.1623e-2)
OXTS_ATTITUDE_STD_RAD = (math.radians(0.03), math.radians(0.03), math.radians(0.1))
MAX_IMU_GAP_S = 0.05
IMU_MARGIN_NS = 200_000_000
GNSS_VEL_VAR_FLOOR = 0.01
"""Smallest per-axis variance [(m/s)^2] of the /gnss/velocity covariance (OXTS velacc can read ~0)."""
MAX_ASPECT_MISMATCH = 0.01
"""Relative difference of the x and y scale factors (image vs S_rect) above which kitti2bag refuses."""


@dataclass
class ConvertOptions:
    """Options of one conversion (the ``dynadepth kitti2bag`` flags)."""

    drive_dir: Path
    calib_dir: Path
    out_dir: Path
    extract_dir: Path | None = None
    cameras: tuple[str, ...] = ("02",)
    storage: str = "mcap"
    distro: str = "humble"
    velodyne: bool = False
    start: int = 0
    frames: int | None = None
    overwrite: bool = False
    progress: bool = True


@dataclass
class ConversionSummary(ConverterSummary):
    """What was written and what was skipped (and why)."""

    imu_source: str = ""
    scans: int = 0

    def format(self) -> str:
        """A few human-readable lines."""
        cams = ", ".join(f"camera {k}: {v} frames" for k, v in self.frames.items())
        return self._format(
            f"{cams}; IMU: {self.imu_samples} samples at {self.imu_rate_hz:.1f} Hz from {self.imu_source} OXTS;"
            f" velodyne scans: {self.scans}",
            MAX_IMU_GAP_S,
            mb_per_s=True,
        )


def _warn(summary: ConversionSummary, text: str) -> None:
    summary.warnings.append(text)
    LOG.warning(text)


def _monotonic(stamps: list[int | None], what: str, summary: ConversionSummary) -> list[bool]:
    """Which entries are usable: parsed and strictly after the last usable one."""
    ok: list[bool] = []
    last = -1
    bad_parse = bad_order = 0
    for s in stamps:
        if s is None:
            ok.append(False)
            bad_parse += 1
        elif s <= last:
            ok.append(False)
            bad_order += 1
        else:
            ok.append(True)
            last = s
    if bad_parse:
        summary.skipped[f"{what}: unparsable timestamp"] += bad_parse
        _warn(summary, f"{what}: {bad_parse} unparsable timestamp lines skipped")
    if bad_order:
        summary.skipped[f"{what}: non-monotonic timestamp"] += bad_order
        _warn(summary, f"{what}: {bad_order} non-monotonic timestamps skipped (duplicates or jumps backwards)")
    return ok


def _select_frames(opts: ConvertOptions, summary: ConversionSummary) -> dict[str, list[tuple[int, int]]]:
    """Per camera: [(file index, stamp_ns)] of the requested range with usable stamps."""
    out: dict[str, list[tuple[int, int]]] = {}
    for cam in opts.cameras:
        cam_dir = opts.drive_dir / f"image_{cam}"
        if not cam_dir.is_dir():
            raise KittiError(f"{cam_dir} not found: the drive has no camera {cam} (use --cameras)")
        stamps = read_timestamps(cam_dir / "timestamps.txt")
        ok = _monotonic(stamps, f"image_{cam}", summary)
        stop = len(stamps) if opts.frames is None else min(len(stamps), opts.start + opts.frames)
        out[cam] = [(i, s) for i, s in enumerate(stamps[:stop]) if i >= opts.start and ok[i] and s is not None]
        if not out[cam]:
            raise KittiError(f"{cam_dir}: no frames in --start {opts.start} --frames {opts.frames}")
    return out


def _load_oxts(opts: ConvertOptions, t_lo: int, t_hi: int, summary: ConversionSummary) -> tuple[np.ndarray, np.ndarray]:
    """(stamps_ns (N,), records (N, 30)) of the OXTS stream within [t_lo, t_hi]."""
    sync_dir = opts.drive_dir / "oxts"
    oxts_dir = sync_dir
    summary.imu_source = "synced"
    if opts.extract_dir is not None:
        if (opts.extract_dir / "oxts").is_dir():
            oxts_dir = opts.extract_dir / "oxts"
            summary.imu_source = "extract"
        else:
            raise KittiError(
                f"{opts.extract_dir / 'oxts'} not found: --extract must be the DATE_drive_XXXX_extract folder"
            )
    if summary.imu_source == "synced":
        _warn(
            summary,
            "WARNING: using the synced OXTS (10 Hz): DynaDepth's IMU terms need the 100 Hz stream of the "
            "*_extract drive (pass --extract DATE/DATE_drive_XXXX_extract); 10 Hz IMU intervals are rejected "
            "by training and weaken the IMU losses",
        )
    stamps = read_timestamps(oxts_dir / "timestamps.txt")
    ok = _monotonic(stamps, "oxts", summary)
    keep_t: list[int] = []
    keep_v: list[np.ndarray] = []
    for i, s in enumerate(stamps):
        if not ok[i] or s is None or s < t_lo or s > t_hi:
            continue
        rec = oxts.read_oxts_file(oxts_dir / "data" / f"{i:010d}.txt")
        if rec is None:
            summary.skipped["oxts: missing or garbled record"] += 1
            continue
        keep_t.append(s)
        keep_v.append(rec)
    if summary.skipped["oxts: missing or garbled record"]:
        _warn(summary, f"oxts: {summary.skipped['oxts: missing or garbled record']} missing/garbled records skipped")
    if len(keep_t) < 2:
        raise KittiError(f"{oxts_dir}: fewer than 2 valid OXTS records cover the selected frames")
    return np.array(keep_t, dtype=np.int64), np.stack(keep_v)


def _static_transforms(
    calib: KittiCalib, cameras: tuple[str, ...], stamp_ns: int
) -> list[tuple[int, str, str, np.ndarray]]:
    tfs = [(stamp_ns, "base_link", "imu_link", np.eye(4))]
    for cam in cameras:
        tfs.append((stamp_ns, "base_link", f"camera_{cam}_optical_frame", np.linalg.inv(calib.camera(cam).T_cam_imu)))
    tfs.append((stamp_ns, "base_link", "velodyne", np.linalg.inv(calib.T_velo_imu)))
    return tfs


def _write_oxts(bag: BagWriter, stamps: np.ndarray, rec: np.ndarray, rate_hz: float) -> None:
    f = oxts.field
    R_odom_imu = oxts.rotation_from_rpy(f(rec, "roll"), f(rec, "pitch"), f(rec, "yaw"))
    q = matrix_to_quat(torch.from_numpy(R_odom_imu)).numpy()
    origin = oxts.MercatorOrigin.from_first_fix(
        float(f(rec[0], "lat")), float(f(rec[0], "lon")), float(f(rec[0], "alt"))
    )
    p = origin.position(f(rec, "lat"), f(rec, "lon"), f(rec, "alt"))
    gyro_var = OXTS_NOISE.gyro_noise**2 * rate_hz
    accel_var = OXTS_NOISE.accel_noise**2 * rate_hz
    att_var = np.square(OXTS_ATTITUDE_STD_RAD)
    pose_acc = np.maximum(f(rec, "pos_accuracy"), 0.05)
    vel_acc = np.maximum(f(rec, "vel_accuracy"), 0.02)
    v_enu = np.stack([f(rec, "ve"), f(rec, "vn"), f(rec, "vu")], axis=1)
    gnss_var = np.maximum(np.nan_to_num(np.square(f(rec, "vel_accuracy")), nan=GNSS_VEL_VAR_FLOOR), GNSS_VEL_VAR_FLOOR)
    for i, s in enumerate(stamps.tolist()):
        gyro = rec[i, [17, 18, 19]]
        accel = rec[i, [11, 12, 13]]
        bag.write(
            "/imu/data",
            IMU,
            s,
            imu_msg(
                s,
                "imu_link",
                gyro,
                accel,
                q[i],
                gyro_cov=[gyro_var] * 3,
                accel_cov=[accel_var] * 3,
                orientation_cov=att_var,
            ),
        )
        pose_cov = np.diag([pose_acc[i] ** 2] * 3 + list(att_var))
        twist_cov = np.diag([vel_acc[i] ** 2] * 3 + [gyro_var] * 3)
        bag.write(
            "/ground_truth/odom",
            ODOMETRY,
            s,
            odometry_msg(
                s, "odom", "base_link", p[i], q[i], rec[i, [8, 9, 10]], gyro, pose_cov=pose_cov, twist_cov=twist_cov
            ),
        )
        bag.write(DEFAULT_TOPICS.gnss_velocity, TWIST_COV, s,
                  gnss_velocity_msg(s, DEFAULT_FRAMES.enu, v_enu[i], np.full(3, gnss_var[i])))


def convert_drive(opts: ConvertOptions) -> ConversionSummary:
    """Convert one drive; returns the summary. Raises :class:`KittiError` on unusable input."""
    started = time.monotonic()
    summary = ConversionSummary()
    if not opts.drive_dir.is_dir():
        raise KittiError(f"drive folder {opts.drive_dir} not found (expected DATE/DATE_drive_XXXX_sync)")
    calib = load_calib(opts.calib_dir)
    for cam in opts.cameras:
        calib.camera(cam)
    frames = _select_frames(opts, summary)
    ref = frames[opts.cameras[0]]
    t_lo, t_hi = ref[0][1] - IMU_MARGIN_NS, ref[-1][1] + IMU_MARGIN_NS
    oxts_t, oxts_v = _load_oxts(opts, t_lo, t_hi, summary)
    summary.imu_rate_hz = float((oxts_t.size - 1) / ((oxts_t[-1] - oxts_t[0]) * 1e-9))
    with BagWriter(opts.out_dir, storage=opts.storage, distro=opts.distro, overwrite=opts.overwrite) as bag:  # type: ignore[arg-type]
        t0 = int(min(ref[0][1], int(oxts_t[0])))
        bag.write("/tf_static", TF_MESSAGE, t0, tf_static_msg(_static_transforms(calib, opts.cameras, t0)))
        _write_oxts(bag, oxts_t, oxts_v, summary.imu_rate_hz)
        summary.imu_samples = int(oxts_t.size)
        _write_images(bag, opts, calib, frames, summary)
    summary.intervals, summary.rejected_intervals = count_rejected_intervals([s for _, s in ref], oxts_t, MAX_IMU_GAP_S)
    if summary.intervals and summary.rejected_intervals == summary.intervals:
        _warn(summary, "every frame interval has IMU gaps: training on this bag will have no IMU terms")
    summary.finish(opts.out_dir, started)
    return summary


def intrinsics_for_image(
    cal: CameraCalib, width: int, height: int, summary: ConversionSummary
) -> tuple[np.ndarray, np.ndarray]:
    """``(K (3, 3), P (3, 4))`` of camera ``cal`` for its PNGs of ``width`` x ``height``.

    The calibration is for ``S_rect_0X``; a downscaled copy of a drive (the same field of view) gets K
    and P scaled (pixel-centre convention, as :func:`dynadepth_core.geometry.undistort.scaled_to_image`)
    and one warning line. A different aspect ratio means a crop, not a scale: :class:`KittiError`.
    """
    if (width, height) == (cal.width, cal.height):
        return cal.K, cal.P_rect
    sx, sy = width / cal.width, height / cal.height
    if abs(sx / sy - 1.0) > MAX_ASPECT_MISMATCH:
        raise KittiError(
            f"image_{cal.name}: PNGs are {width}x{height} but S_rect_{cal.name} is {cal.width}x{cal.height} "
            f"(aspect {width / height:.3f} vs {cal.width / cal.height:.3f}): cropped images cannot use this "
            "calibration; convert the original rectified images or fix calib_cam_to_cam.txt"
        )
    K = scale_intrinsic_rows(cal.K, sx, sy)
    P = scale_intrinsic_rows(cal.P_rect, sx, sy)
    _warn(summary, f"image_{cal.name}: PNGs are {width}x{height}, S_rect_{cal.name} is {cal.width}x{cal.height}: "
                   f"K and P scaled by {sx:.4f} x {sy:.4f} (fx {cal.K[0, 0]:.1f} -> {K[0, 0]:.1f} px)")
    return K, P


def _write_images(
    bag: BagWriter,
    opts: ConvertOptions,
    calib: KittiCalib,
    frames: dict[str, list[tuple[int, int]]],
    summary: ConversionSummary,
) -> None:
    total = sum(len(v) for v in frames.values())
    bar = progress_bar(total=total, desc="kitti2bag", unit="img", enabled=opts.progress)
    for cam in opts.cameras:
        cal = calib.camera(cam)
        frame_id = f"camera_{cam}_optical_frame"
        written = 0
        scaled: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        for index, stamp in frames[cam]:
            bar.update(1)
            png = opts.drive_dir / f"image_{cam}" / "data" / f"{index:010d}.png"
            img = cv2.imread(str(png), cv2.IMREAD_COLOR) if png.is_file() else None
            if img is None:
                summary.skipped[f"image_{cam}: missing or unreadable png"] += 1
                continue
            rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            h, w = rgb.shape[:2]
            if (w, h) not in scaled:
                scaled[(w, h)] = intrinsics_for_image(cal, w, h, summary)
            K_img, P_img = scaled[(w, h)]
            info = camera_info_msg(stamp, frame_id, K_img, w, h)
            info = dataclasses.replace(info, p=P_img.reshape(12).astype(np.float64))
            bag.write(f"/camera_{cam}/camera_info", CAMERA_INFO, stamp, info)
            bag.write(f"/camera_{cam}/image_raw", IMAGE, stamp, image_msg(stamp, frame_id, rgb))
            written += 1
        summary.frames[cam] = written
        if summary.skipped[f"image_{cam}: missing or unreadable png"]:
            _warn(
                summary,
                f"image_{cam}: {summary.skipped[f'image_{cam}: missing or unreadable png']} missing images skipped",
            )
    bar.close()
    if opts.velodyne:
        _write_velodyne(bag, opts, frames[opts.cameras[0]], summary)


def _write_velodyne(
    bag: BagWriter, opts: ConvertOptions, ref: list[tuple[int, int]], summary: ConversionSummary
) -> None:
    velo_dir = opts.drive_dir / "velodyne_points"
    if not velo_dir.is_dir():
        _warn(summary, f"--velodyne given but {velo_dir} does not exist: no scans written")
        return
    stamps = read_timestamps(velo_dir / "timestamps.txt")
    for index, _ in ref:
        s = stamps[index] if index < len(stamps) else None
        scan = read_scan(velo_dir / "data" / f"{index:010d}.bin")
        if s is None or scan is None:
            summary.skipped["velodyne: missing or malformed scan"] += 1
            continue
        bag.write("/velodyne_points", POINT_CLOUD2, s, point_cloud2_msg(s, "velodyne", scan))
        summary.scans += 1
