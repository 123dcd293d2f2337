"""EuRoC / ASL folder -> rosbag2 bag (``dynadepth euroc2bag``), streaming and atomic.

What goes where (docs/EUROC.md; mapping preset ``config/mappings/euroc.yaml``, auto-detected):

* ``/cam0/image_raw`` (mono8, as recorded) + ``/cam0/camera_info`` per camera (``cam1`` with
  ``--stereo``), frame ``camN_optical_frame``, stamps from ``camN/data.csv``. CameraInfo: K from
  ``intrinsics``, size from ``resolution``, ``D`` from ``distortion_coefficients`` (radial-tangential
  -> ``plumb_bob`` k1 k2 p1 p2 0, equidistant -> ``equidistant``), R = I and P = the pinhole image's
  K (:func:`dynadepth_core.geometry.undistort.pinhole_K`, alpha 0) so ROS tools and our estimator
  undistort to the same image.
* ``/imu0`` (sensor_msgs/Imu, frame ``imu_link``) at the native rate, covariances from the noise
  densities of ``imu0/sensor.yaml`` (variance = density^2 x rate), no orientation (REP 145: -1).
* ``/ground_truth/odom`` from ``state_groundtruth_estimate0`` when present: ``base_link`` in ``odom``
  (the Vicon/Leica world frame R, z up), ``T_odom_base = T_RS T_BS^-1``, the twist in ``base_link``
  axes (linear from ``v_RS_R``, angular from the orientation differences of neighbouring rows).
* ``/tf_static`` once (latched): ``base_link -> imu_link`` and ``base_link -> camN_optical_frame``
  from each sensor's ``T_BS`` (the ASL body frame is ``base_link``).

Images are read one at a time and written immediately; the CSV tables are read line by line (the
ground truth, 17 numbers a row, is held to difference the orientations). The bag appears under its
final name only when complete (:class:`~dynadepth_core.data.bag_writer.BagWriter`).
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
    BagWriter,
    camera_info_msg,
    imu_msg,
    odometry_msg,
    tf_static_msg,
    typestore_for,
)
from dynadepth_core.data.converter_summary import ConverterSummary
from dynadepth_core.data.euroc.asl import T_BS as read_T_BS
from dynadepth_core.data.euroc.asl import AslCamera, csv_rows, find_mav0, read_camera, read_imu, read_sensor_yaml
from dynadepth_core.data.euroc.errors import EurocError
from dynadepth_core.geometry.so3 import matrix_to_quat, quat_to_matrix, so3_log
from dynadepth_core.geometry.undistort import calibration_from_arrays, pinhole_K
from dynadepth_core.progress import progress_bar

LOG = logging.getLogger("dynadepth.euroc2bag")

MAX_IMU_GAP_S = 0.05
GT_POSE_VAR = (1e-6, 1e-6)  # nominal (1 mm)^2, (1 mrad)^2 of the ASL batch ground-truth solution
GT_TWIST_VAR = (1e-4, 1e-4)  # nominal (1 cm/s)^2, (10 mrad/s)^2
IMU_FRAME = "imu_link"


@dataclass
class EurocOptions:
    """Options of one conversion (the ``dynadepth euroc2bag`` flags)."""

    asl_dir: Path
    out_dir: Path
    stereo: bool = False
    storage: str = "mcap"
    distro: str = "humble"
    overwrite: bool = False
    progress: bool = True


@dataclass
class EurocSummary(ConverterSummary):
    """What was written and what was skipped (and why)."""

    gt_poses: int = 0
    gt_covers_frames: int = 0

    def format(self) -> str:
        """A few human-readable lines."""
        cams = ", ".join(f"{k}: {v} frames" for k, v in self.frames.items())
        return self._format(
            f"{cams}; IMU: {self.imu_samples} samples at {self.imu_rate_hz:.1f} Hz; ground truth: {self.gt_poses} "
            f"poses (covering {self.gt_covers_frames} of the cam0 frames)",
            MAX_IMU_GAP_S,
        )


def _warn(summary: EurocSummary, text: str) -> None:
    summary.warnings.append(text)
    LOG.warning(text)


def _skip(summary: EurocSummary, what: str, n: int = 1) -> None:
    summary.skipped[what] += n


def _report_skips(summary: EurocSummary, prefix: str) -> None:
    for what, n in sorted(summary.skipped.items()):
        if what.startswith(prefix):
            _warn(summary, f"{what}: {n} skipped")


def _numeric_rows(path: Path, columns: int, what: str, summary: EurocSummary) -> tuple[np.ndarray, np.ndarray]:
    """(stamps_ns (N,) int64 strictly increasing, values (N, columns - 1)) of a numeric data.csv."""
    stamps: list[int] = []
    values: list[list[float]] = []
    last = -1
    for _, fields in csv_rows(path, columns):
        if fields is None:
            _skip(summary, f"{what}: malformed row")
            continue
        try:
            row = [float(v) for v in fields[1:columns]]
        except ValueError:
            _skip(summary, f"{what}: malformed row")
            continue
        if not all(math.isfinite(v) for v in row):
            _skip(summary, f"{what}: non-finite value")
            continue
        stamp = int(fields[0])
        if stamp <= last:
            _skip(summary, f"{what}: non-monotonic timestamp")
            continue
        last = stamp
        stamps.append(stamp)
        values.append(row)
    _report_skips(summary, what)
    return np.asarray(stamps, dtype=np.int64), np.asarray(values, dtype=np.float64).reshape(-1, columns - 1)


def _image_rows(cam_dir: Path, what: str, summary: EurocSummary) -> list[tuple[int, Path]]:
    """[(stamp_ns, png path)] of a camera's data.csv, strictly increasing stamps."""
    out: list[tuple[int, Path]] = []
    last = -1
    for _, fields in csv_rows(cam_dir / "data.csv", 2):
        if fields is None:
            _skip(summary, f"{what}: malformed data.csv row")
            continue
        stamp = int(fields[0])
        if stamp <= last:
            _skip(summary, f"{what}: non-monotonic timestamp")
            continue
        last = stamp
        out.append((stamp, cam_dir / "data" / fields[1]))
    return out


def _mono8_msg(stamp_ns: int, frame_id: str, grey: np.ndarray, distro: str) -> object:
    """sensor_msgs/Image ``mono8`` from ``grey (H, W) uint8`` (the camera's own encoding, no colour copy)."""
    ts = typestore_for(distro)
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    header = ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
    h, w = grey.shape
    return ts.types[IMAGE](header=header, height=h, width=w, encoding="mono8", is_bigendian=0, step=w,
                           data=np.ascontiguousarray(grey).reshape(-1))


def _camera_info(cam: AslCamera, stamp_ns: int, frame_id: str, distro: str) -> object:
    info = camera_info_msg(stamp_ns, frame_id, cam.K, cam.width, cam.height, D=cam.D, typestore=typestore_for(distro))
    calib = calibration_from_arrays(cam.K, cam.width, cam.height, cam.distortion_model, cam.D)
    P = np.zeros((3, 4))
    P[:, :3] = pinhole_K(calib)
    return dataclasses.replace(info, distortion_model=cam.distortion_model, p=P.reshape(12))


def _read_grey(png: Path, summary: EurocSummary, what: str) -> np.ndarray | None:
    img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED) if png.is_file() else None
    if img is None:
        _skip(summary, f"{what}: missing or unreadable png")
        return None
    if img.dtype == np.uint16:
        img = np.right_shift(img, 8).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return img


def _write_imu(bag: BagWriter, imu_dir: Path, summary: EurocSummary, distro: str) -> np.ndarray:
    imu = read_imu(imu_dir)
    stamps, rows = _numeric_rows(imu_dir / "data.csv", 7, "imu0", summary)
    if stamps.size < 2:
        raise EurocError(f"{imu_dir / 'data.csv'}: fewer than 2 valid IMU samples")
    rate = float((stamps.size - 1) / ((stamps[-1] - stamps[0]) * 1e-9))
    summary.imu_rate_hz = rate
    nominal = imu.rate_hz or rate
    gyro_cov = None if imu.gyro_noise is None else [imu.gyro_noise**2 * nominal] * 3
    accel_cov = None if imu.accel_noise is None else [imu.accel_noise**2 * nominal] * 3
    ts = typestore_for(distro)
    for s, row in zip(stamps.tolist(), rows, strict=True):
        bag.write("/imu0", IMU, s, imu_msg(s, IMU_FRAME, row[:3], row[3:], gyro_cov=gyro_cov, accel_cov=accel_cov,
                                           typestore=ts))
    summary.imu_samples = int(stamps.size)
    return stamps


def _write_ground_truth(bag: BagWriter, gt_dir: Path, summary: EurocSummary, distro: str) -> np.ndarray:
    """Write /ground_truth/odom; returns its stamps (empty when the folder is absent)."""
    if not gt_dir.is_dir():
        return np.zeros(0, dtype=np.int64)
    data = read_sensor_yaml(gt_dir / "sensor.yaml") if (gt_dir / "sensor.yaml").is_file() else {}
    T_base_s = read_T_BS(data, gt_dir / "sensor.yaml") if "T_BS" in data else np.eye(4)
    stamps, rows = _numeric_rows(gt_dir / "data.csv", 17, "state_groundtruth_estimate0", summary)
    if stamps.size == 0:
        _warn(summary, f"{gt_dir / 'data.csv'}: no valid rows: no /ground_truth/odom written")
        return stamps
    q_wxyz = rows[:, 3:7]
    norm = np.linalg.norm(q_wxyz, axis=1)
    good = norm > 0.5
    if not good.all():
        _skip(summary, "state_groundtruth_estimate0: invalid quaternion", int((~good).sum()))
        _report_skips(summary, "state_groundtruth_estimate0: invalid")
        stamps, rows, q_wxyz, norm = stamps[good], rows[good], q_wxyz[good], norm[good]
    q_xyzw = np.concatenate([q_wxyz[:, 1:], q_wxyz[:, :1]], axis=1) / norm[:, None]
    R_rs = quat_to_matrix(torch.from_numpy(q_xyzw)).numpy()
    T_rs = np.tile(np.eye(4), (stamps.size, 1, 1))
    T_rs[:, :3, :3], T_rs[:, :3, 3] = R_rs, rows[:, :3]
    T_odom_base = T_rs @ np.linalg.inv(T_base_s)
    R_ob = T_odom_base[:, :3, :3]
    # body rates from the orientation of the neighbouring rows (central differences, one-sided at the ends)
    w_base = np.zeros((stamps.size, 3))
    if stamps.size >= 2:
        lo = np.clip(np.arange(stamps.size) - 1, 0, stamps.size - 1)
        hi = np.clip(np.arange(stamps.size) + 1, 0, stamps.size - 1)
        dt = (stamps[hi] - stamps[lo]) * 1e-9
        dR = np.swapaxes(R_ob[lo], 1, 2) @ R_ob[hi]
        w_base = so3_log(torch.from_numpy(dR)).numpy() / dt[:, None]
    # velocity of base_link's origin in base axes: v_S (world axes) + w x (p_base - p_S), rotated into base
    lever_w = T_odom_base[:, :3, 3] - rows[:, :3]
    w_world = np.einsum("nij,nj->ni", R_ob, w_base)
    v_base = np.einsum("nji,nj->ni", R_ob, rows[:, 7:10] + np.cross(w_world, lever_w))
    q_ob = matrix_to_quat(torch.from_numpy(np.ascontiguousarray(R_ob))).numpy()
    pose_cov = [GT_POSE_VAR[0]] * 3 + [GT_POSE_VAR[1]] * 3
    twist_cov = [GT_TWIST_VAR[0]] * 3 + [GT_TWIST_VAR[1]] * 3
    ts = typestore_for(distro)
    for i, s in enumerate(stamps.tolist()):
        bag.write("/ground_truth/odom", ODOMETRY, s, odometry_msg(
            s, "odom", "base_link", T_odom_base[i, :3, 3], q_ob[i], v_base[i], w_base[i], pose_cov=pose_cov,
            twist_cov=twist_cov, typestore=ts))
    summary.gt_poses = int(stamps.size)
    return stamps


def convert_asl(opts: EurocOptions) -> EurocSummary:
    """Convert one ASL folder; returns the summary. Raises :class:`EurocError` on unusable input."""
    started = time.monotonic()
    summary = EurocSummary()
    mav0 = find_mav0(Path(opts.asl_dir))
    names = ["cam0", "cam1"] if opts.stereo else ["cam0"]
    for name in names:
        if not (mav0 / name).is_dir():
            raise EurocError(f"{mav0 / name} not found: drop --stereo for a monocular recording")
    cams = {name: read_camera(mav0 / name) for name in names}
    imu = read_imu(mav0 / "imu0")
    rows = {name: _image_rows(mav0 / name, name, summary) for name in names}
    if not rows["cam0"]:
        raise EurocError(f"{mav0 / 'cam0' / 'data.csv'}: no valid image rows")
    t0 = rows["cam0"][0][0]
    with BagWriter(opts.out_dir, storage=opts.storage, distro=opts.distro, overwrite=opts.overwrite) as bag:
        tfs = [(t0, "base_link", IMU_FRAME, imu.T_base_imu)]
        tfs += [(t0, "base_link", f"{n}_optical_frame", c.T_base_cam) for n, c in cams.items()]
        bag.write("/tf_static", TF_MESSAGE, t0, tf_static_msg(tfs, typestore=bag.typestore))
        imu_stamps = _write_imu(bag, mav0 / "imu0", summary, opts.distro)
        gt_stamps = _write_ground_truth(bag, mav0 / "state_groundtruth_estimate0", summary, opts.distro)
        written = _write_images(bag, opts, cams, rows, summary)
    summary.intervals, summary.rejected_intervals = count_rejected_intervals(written, imu_stamps, MAX_IMU_GAP_S)
    if gt_stamps.size:
        covered = sum(1 for s in written if gt_stamps[0] <= s <= gt_stamps[-1])
        summary.gt_covers_frames = covered
        if covered == 0:
            _warn(summary, "the ground truth does not overlap the cam0 frames: `dynadepth eval` has nothing to score")
    if summary.intervals and summary.rejected_intervals == summary.intervals:
        _warn(summary, "every frame interval has IMU gaps: training on this bag will have no IMU terms")
    summary.finish(opts.out_dir, started)
    return summary


def _write_images(
    bag: BagWriter, opts: EurocOptions, cams: dict[str, AslCamera], rows: dict[str, list[tuple[int, Path]]],
    summary: EurocSummary,
) -> list[int]:
    """Write every camera's images + CameraInfo; returns the stamps of the cam0 frames written."""
    total = sum(len(v) for v in rows.values())
    written_cam0: list[int] = []
    with progress_bar(total=total, desc="euroc2bag", unit="img", enabled=opts.progress) as bar:
        for name, cam in cams.items():
            frame_id = f"{name}_optical_frame"
            written = 0
            for stamp, png in rows[name]:
                bar.update(1)
                grey = _read_grey(png, summary, name)
                if grey is None:
                    continue
                if grey.shape != (cam.height, cam.width):
                    _skip(summary, f"{name}: image size differs from sensor.yaml resolution")
                    continue
                bag.write(f"/{name}/camera_info", CAMERA_INFO, stamp, _camera_info(cam, stamp, frame_id, opts.distro))
                bag.write(f"/{name}/image_raw", IMAGE, stamp, _mono8_msg(stamp, frame_id, grey, opts.distro))
                written += 1
                if name == "cam0":
                    written_cam0.append(stamp)
            summary.frames[name] = written
            _report_skips(summary, f"{name}:")
    if not written_cam0:
        raise EurocError(f"no readable cam0 image in {opts.asl_dir}: every PNG listed in cam0/data.csv is missing")
    return written_cam0
