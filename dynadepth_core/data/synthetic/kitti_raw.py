"""Write a synthetic drive in KITTI raw layout (so the KITTI converter can be tested without KITTI).

Layout under ``DIR`` (``DATE`` from the first stamp, ``NNNN`` = seed + 1)::

    DATE/calib_cam_to_cam.txt  calib_imu_to_velo.txt  calib_velo_to_cam.txt
    DATE/DATE_drive_NNNN_sync/image_02/data/0000000000.png ...   image_02/timestamps.txt
    DATE/DATE_drive_NNNN_sync/image_03/data/...                  image_03/timestamps.txt
    DATE/DATE_drive_NNNN_sync/oxts/data/0000000000.txt ...       oxts/timestamps.txt, dataformat.txt
    DATE/DATE_drive_NNNN_extract/oxts/data/*.txt, timestamps.txt, dataformat.txt   (IMU rate)

The ``sync`` OXTS has one record per image (at the image stamps, IMU signals interpolated); the
``extract`` OXTS has every IMU sample (100 Hz by default), like KITTI's unsynced extract. The world
frame is ENU with the street along east, origin at (REF_LAT, REF_LON, REF_ALT); lat/lon come from
the inverse of the devkit's Mercator projection whose scale is ``cos(lat of the first record)``,
so the devkit's ``convertOxtsToPose`` recovers the street-frame positions relative to the first
record exactly. Calibration chain (KITTI's): ``x_img = P_rect_0X R_rect_00 T_cam0_velo T_velo_imu
x_imu`` with ``R_rect_00 = I``; the numbers reproduce this drive's ``T_cb`` and intrinsics at the
rendered image size (``S_rect_0X``).
"""

from __future__ import annotations

import math
import os
import shutil
import time
from pathlib import Path

import numpy as np
from PIL import Image

from dynadepth_core.data.synthetic.drive import Frame, SyntheticDrive
from dynadepth_core.data.synthetic.errors import SynthError

REF_LAT_DEG, REF_LON_DEG, REF_ALT_M = 49.011, 8.4236, 112.0
EARTH_RADIUS_M = 6378137.0
CAM0_TO_CAM2_M = 0.06
"""KITTI's colour camera 02 is about 6 cm left of grey camera 00 (P_rect_02[0, 3] / fx)."""
T_VELO_IMU_T = np.array([-0.81, 0.32, -0.80])
"""KITTI-like IMU -> Velodyne translation [m] (axes aligned)."""

OXTS_FORMAT = """lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),  0 = level, positive = left side up (-pi..pi)
pitch: pitch angle (rad), 0 = level, positive = front down (-pi/2..pi/2)
yaw:   heading (rad),     0 = east,  positive = counter clockwise (-pi..pi)
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
az:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy:  velocity accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status (see navstat_to_string)
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver (see gps_mode_to_string)
velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)
orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)
"""


def kitti_stamp(stamp_ns: int) -> str:
    """ns since the epoch -> KITTI's ``YYYY-MM-DD HH:MM:SS.fffffffff`` (UTC)."""
    sec, frac = divmod(int(stamp_ns), 1_000_000_000)
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(sec)) + f".{frac:09d}"


def _mercator_scale(first_north_m: float) -> float:
    """cos(latitude) of the first record (fixed point: the latitude depends on the scale)."""
    scale = math.cos(math.radians(REF_LAT_DEG))
    for _ in range(4):
        lat = _lat_lon(scale, np.array([0.0]), np.array([first_north_m]))[0][0]
        scale = math.cos(math.radians(float(lat)))
    return scale


def _lat_lon(scale: float, east: np.ndarray, north: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse devkit Mercator: ENU offsets from the reference point [m] -> (lat, lon) [deg]."""
    mx0 = scale * math.radians(REF_LON_DEG) * EARTH_RADIUS_M
    my0 = scale * EARTH_RADIUS_M * math.log(math.tan(math.radians(90.0 + REF_LAT_DEG) / 2.0))
    lon = np.degrees((mx0 + east) / (scale * EARTH_RADIUS_M))
    lat = np.degrees(2.0 * np.arctan(np.exp((my0 + north) / (scale * EARTH_RADIUS_M)))) - 90.0
    return lat, lon


def oxts_records(
    scale: float, drive: SyntheticDrive, t_s: np.ndarray, gyro: np.ndarray, accel: np.ndarray
) -> np.ndarray:
    """The 30 OXTS fields (N, 30) at drive times ``t_s`` (N,) with IMU signals ``gyro, accel (N, 3)``."""
    st = drive.trajectory.state(t_s)
    R = st.R_wb
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1, 1))
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    lat, lon = _lat_lon(scale, st.p_wb[:, 0], st.p_wb[:, 1])
    alt = REF_ALT_M + st.p_wb[:, 2]
    ve, vn, vu = st.v_w[:, 0], st.v_w[:, 1], st.v_w[:, 2]
    cy, sy = np.cos(yaw), np.sin(yaw)

    def level(vec_w: np.ndarray) -> np.ndarray:  # world vector -> (forward, left, up) of the heading frame
        return np.stack((cy * vec_w[:, 0] + sy * vec_w[:, 1], -sy * vec_w[:, 0] + cy * vec_w[:, 1], vec_w[:, 2]), 1)

    v_flu = level(st.v_w)
    f_w = np.einsum("nij,nj->ni", R, accel)  # measured specific force in world axes
    a_flu = level(f_w)
    w_flu = level(np.einsum("nij,nj->ni", R, gyro))
    n = t_s.shape[0]
    status = np.tile(np.array([0.05, 0.02, 4, 10, 4, 4, 0], dtype=np.float64), (n, 1))
    return np.concatenate(
        (
            np.stack((lat, lon, alt, roll, pitch, yaw, vn, ve), 1),
            v_flu[:, :2],
            vu[:, None],
            accel,
            a_flu,
            gyro,
            w_flu,
            status,
        ),
        1,
    )


def _format_oxts(rec: np.ndarray) -> str:
    head = " ".join(f"{v:.15g}" for v in rec[:25])
    return head + " " + " ".join(str(int(v)) for v in rec[25:]) + "\n"


def _calib_text(drive: SyntheticDrive) -> tuple[str, str, str]:
    """(calib_cam_to_cam, calib_imu_to_velo, calib_velo_to_cam) file contents."""
    cfg = drive.cfg
    K = drive.K
    fx = K[0, 0]
    T_velo_imu = np.eye(4)
    T_velo_imu[:3, 3] = T_VELO_IMU_T
    # x_cam2 = x_cam0 + [CAM0_TO_CAM2_M, 0, 0]  (P_rect_02[0, 3] = fx * 0.06)
    T_c2_c0 = np.eye(4)
    T_c2_c0[0, 3] = CAM0_TO_CAM2_M
    T_cam0_velo = np.linalg.inv(T_c2_c0) @ drive.cfg.rig.T_cb() @ np.linalg.inv(T_velo_imu)
    stamp = "09-Jan-2012 13:57:47"

    def m(a: np.ndarray) -> str:
        return " ".join(f"{float(v):.12e}" for v in np.asarray(a).reshape(-1))

    cam = [f"calib_time: {stamp}", "corner_dist: 9.950000e-02"]
    # Camera offsets along x in the cam0 frame: 00 at 0, 01 at baseline, 02 at -0.06, 03 at -0.06 + baseline.
    x_off = {"00": 0.0, "01": cfg.rig.baseline_m, "02": -CAM0_TO_CAM2_M, "03": cfg.rig.baseline_m - CAM0_TO_CAM2_M}
    for name, xo in x_off.items():
        P = np.concatenate((K, np.array([[-fx * xo], [0.0], [0.0]])), 1)
        cam += [
            f"S_{name}: {float(cfg.width):.6e} {float(cfg.height):.6e}",
            f"K_{name}: {m(K)}",
            f"D_{name}: {m(np.zeros(5))}",
            f"R_{name}: {m(np.eye(3))}",
            f"T_{name}: {m(np.array([-xo, 0.0, 0.0]))}",
            f"S_rect_{name}: {float(cfg.width):.6e} {float(cfg.height):.6e}",
            f"R_rect_{name}: {m(np.eye(3))}",
            f"P_rect_{name}: {m(P)}",
        ]
    imu = [f"calib_time: {stamp}", f"R: {m(T_velo_imu[:3, :3])}", f"T: {m(T_velo_imu[:3, 3])}"]
    velo = [
        f"calib_time: {stamp}",
        f"R: {m(T_cam0_velo[:3, :3])}",
        f"T: {m(T_cam0_velo[:3, 3])}",
        "delta_f: 0.000000e+00 0.000000e+00",
        "delta_c: 0.000000e+00 0.000000e+00",
    ]
    return "\n".join(cam) + "\n", "\n".join(imu) + "\n", "\n".join(velo) + "\n"


class KittiRawWriter:
    """Collects frames of a drive and writes the KITTI raw layout (atomic: temp dir + rename).

    The drive must render the right camera (``DriveConfig.render_right = True``) for image_03.
    """

    def __init__(self, out_dir: str | os.PathLike[str], drive: SyntheticDrive, overwrite: bool = False) -> None:
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not overwrite:
            raise SynthError(f"KITTI output {self.out_dir} exists already: choose another --kitti-raw or --overwrite")
        self.drive = drive
        self.overwrite = overwrite
        stamps, _ = drive.frame_times()
        self.date = time.strftime("%Y_%m_%d", time.gmtime(int(stamps[0]) // 1_000_000_000))
        self.drive_name = f"{self.date}_drive_{(drive.cfg.seed + 1) % 10000:04d}"
        self.out_dir.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(_mkdtemp(self.out_dir))
        self.sync = self.tmp / self.date / f"{self.drive_name}_sync"
        for cam in ("image_02", "image_03"):
            (self.sync / cam / "data").mkdir(parents=True)
        self.stamps: list[int] = []

    def add_frame(self, fr: Frame) -> None:
        """Write the PNGs of one frame (left, and right when rendered)."""
        name = f"{fr.index:010d}.png"
        Image.fromarray(fr.rgb).save(self.sync / "image_02" / "data" / name)
        if fr.rgb_right is not None:
            Image.fromarray(fr.rgb_right).save(self.sync / "image_03" / "data" / name)
        self.stamps.append(fr.stamp_ns)

    def finish(self) -> Path:
        """Write timestamps, OXTS (sync + extract) and calibration, then move into place."""
        try:
            self._write_rest()
            if self.out_dir.exists():
                shutil.rmtree(self.out_dir)
            os.replace(self.tmp, self.out_dir)
        except BaseException:
            shutil.rmtree(self.tmp, ignore_errors=True)
            raise
        return self.out_dir

    def abort(self) -> None:
        """Remove the partial output."""
        shutil.rmtree(self.tmp, ignore_errors=True)

    def _write_rest(self) -> None:
        drive = self.drive
        day = self.tmp / self.date
        ts_text = "".join(kitti_stamp(s) + "\n" for s in self.stamps)
        for cam in ("image_02", "image_03"):
            (self.sync / cam / "timestamps.txt").write_text(ts_text)
        cam_txt, imu_txt, velo_txt = _calib_text(drive)
        (day / "calib_cam_to_cam.txt").write_text(cam_txt)
        (day / "calib_imu_to_velo.txt").write_text(imu_txt)
        (day / "calib_velo_to_cam.txt").write_text(velo_txt)
        imu = drive.imu()
        t_imu = (imu.stamps_ns - drive.cfg.start_ns).astype(np.float64) * 1e-9
        frame_stamps = np.asarray(self.stamps, dtype=np.int64)
        t_frames = (frame_stamps - drive.cfg.start_ns).astype(np.float64) * 1e-9
        first_north = float(drive.trajectory.state(np.array([t_frames[0]])).p_wb[0, 1])
        scale = _mercator_scale(first_north)
        # Synced: one record per image, IMU signals interpolated at the image stamps.
        g = np.stack([np.interp(t_frames, t_imu, imu.gyro[:, i]) for i in range(3)], 1)
        a = np.stack([np.interp(t_frames, t_imu, imu.accel[:, i]) for i in range(3)], 1)
        self._write_oxts(self.sync / "oxts", frame_stamps, oxts_records(scale, drive, t_frames, g, a))
        # Extract: every IMU sample, with the same Mercator scale (its first record starts 0.2 s
        # earlier; the scale differs by ~1e-9 relative, far below a millimetre over a drive).
        ext = day / f"{self.drive_name}_extract" / "oxts"
        self._write_oxts(ext, imu.stamps_ns, oxts_records(scale, drive, t_imu, imu.gyro, imu.accel))

    @staticmethod
    def _write_oxts(folder: Path, stamps: np.ndarray, records: np.ndarray) -> None:
        (folder / "data").mkdir(parents=True, exist_ok=True)
        for i, rec in enumerate(records):
            (folder / "data" / f"{i:010d}.txt").write_text(_format_oxts(rec))
        (folder / "timestamps.txt").write_text("".join(kitti_stamp(int(s)) + "\n" for s in stamps))
        (folder / "dataformat.txt").write_text(OXTS_FORMAT)


def _mkdtemp(final: Path) -> str:
    import tempfile

    return tempfile.mkdtemp(prefix=f".{final.name}.partial-", dir=final.parent)
