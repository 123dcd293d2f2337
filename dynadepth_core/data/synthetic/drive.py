"""Generate a synthetic drive: trajectory + rig + world -> rendered frames, IMU, ground truth -> bag.

The bag follows the project schema (``bags/README.md``, :mod:`dynadepth_core.data.schema`):
``/camera/image_raw`` (rgb8) or ``/camera/image_raw/compressed``, ``/camera/camera_info``,
``/imu/data`` (``imu_link``, REP 145 covariances, no orientation), ``/tf_static``
(``base_link -> imu_link`` identity, ``base_link -> camera_optical_frame``), ``/ground_truth/depth``
(32FC1, NaN invalid, same stamp as the image), ``/ground_truth/odom`` (``base_link`` in
``odom`` at every frame stamp, twist in ``base_link`` axes) and ``/gnss/velocity`` (a simulated
receiver's ENU velocity at 10 Hz with white noise + a slowly varying bias, :mod:`.gnss`).
``base_link`` *is* the IMU frame.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from dynadepth_core.data.schema import DEFAULT_FRAMES, DEFAULT_TOPICS, BagTopics, FrameIds
from dynadepth_core.data.synthetic.degrade import DEGRADATIONS, Degrader
from dynadepth_core.data.synthetic.errors import SynthError
from dynadepth_core.data.synthetic.gnss import GnssModel, gnss_times, simulate_gnss_velocity
from dynadepth_core.data.synthetic.renderer import Renderer
from dynadepth_core.data.synthetic.rig import SyntheticRig, load_rig
from dynadepth_core.data.synthetic.trajectory import SideSlipTrajectory, VehicleTrajectory, pose_matrix
from dynadepth_core.data.synthetic.world import Scene, ego_lane, generate_scene, style_for_seed
from dynadepth_core.imu.simulate import ImuSamples, imu_from_trajectory
from dynadepth_core.imu.types import TrajectoryState
from dynadepth_core.progress import progress_bar

if TYPE_CHECKING:
    from dynadepth_core.data.synthetic.sensor import SensorModel

DEFAULT_START_NS = 1_317_000_000_000_000_000
"""Stamp of the first frame: 2011-09-26 01:20:00 UTC, a KITTI-raw-like date [ns since the epoch]."""

IMU_MARGIN_S = 0.2
"""The IMU stream starts this long before the first frame and ends this long after the last [s]."""


@dataclass
class DriveConfig:
    """Options of one synthetic drive (the flags of ``dynadepth synth``)."""

    seed: int = 0
    frames: int = 200
    width: int = 640
    height: int = 192
    camera_rate_hz: float = 10.0
    imu_rate_hz: float = 100.0
    degrade: str = "none"
    noise_free_imu: bool = False
    supersample: int = 2
    style_index: int | None = None
    render_right: bool = False
    start_ns: int = DEFAULT_START_NS
    rig: SyntheticRig = field(default_factory=load_rig)
    world: str = "default"  # default | randomized | heldout (randomize.py, docs/SYNTHETIC.md)
    motion: str = "vehicle"  # vehicle (the world's drive) | handheld (a 6-DoF walk) | drone (EuRoC MAV-like)
    gnss: GnssModel | None = field(default_factory=GnssModel)  # None: no /gnss/velocity topic
    fx_over_w: float | None = None  # randomized/heldout: focal length fx / W instead of the drawn one (fy = fx)
    side_slip: bool = False  # vehicle motion: a mounting yaw and a slow side slip (trajectory.SideSlipTrajectory)

    def validate(self) -> None:
        """Raise :class:`SynthError` naming the first bad value."""
        if self.frames < 3:
            raise SynthError(f"--frames {self.frames}: a drive needs at least 3 frames (one triplet)")
        if not (8 <= self.width <= 4096 and 8 <= self.height <= 4096):
            raise SynthError(f"--width/--height {self.width}x{self.height}: use 8..4096 pixels each")
        if not 0.5 <= self.camera_rate_hz <= 100.0:
            raise SynthError(f"--camera-rate {self.camera_rate_hz}: use 0.5..100 Hz")
        if not 10.0 <= self.imu_rate_hz <= 1000.0:
            raise SynthError(f"--imu-rate {self.imu_rate_hz}: use 10..1000 Hz")
        if self.imu_rate_hz < self.camera_rate_hz:
            raise SynthError(f"--imu-rate {self.imu_rate_hz} is below --camera-rate {self.camera_rate_hz}")
        if self.fx_over_w is not None:
            if self.world == "default":
                raise SynthError("--fx-over-w applies to --world randomized/heldout; the default world's "
                                 "intrinsics come from the rig (--rig YAML)")
            if not 0.2 <= self.fx_over_w <= 3.0:
                raise SynthError(f"--fx-over-w {self.fx_over_w}: use a focal length of 0.2..3.0 image widths")
        if self.side_slip and self.motion != "vehicle":
            raise SynthError(f"--side-slip is a car's (--motion vehicle); --motion {self.motion} has its own sway")
        if self.degrade not in DEGRADATIONS:
            raise SynthError(f"--degrade {self.degrade!r}: use one of {', '.join(DEGRADATIONS)}")
        from dynadepth_core.data.synthetic.randomize import MOTIONS, WORLDS

        if self.world not in WORLDS:
            raise SynthError(f"--world {self.world!r}: use one of {', '.join(WORLDS)}")
        if self.motion not in MOTIONS:
            raise SynthError(f"--motion {self.motion!r}: use one of {', '.join(MOTIONS)}")
        if self.gnss is not None:
            self.gnss.validate()


@dataclass
class Frame:
    """One rendered frame: ``rgb (H, W, 3) uint8``, ``depth (H, W) float32`` (NaN invalid),
    ``T_wb (4, 4)`` IMU/base pose in the street frame, ``state`` its exact kinematics."""

    index: int
    stamp_ns: int
    t_s: float
    rgb: np.ndarray
    depth: np.ndarray
    T_wb: np.ndarray
    state: TrajectoryState
    rgb_right: np.ndarray | None = None


class SyntheticDrive:
    """The deterministic pieces of one drive (trajectory, scene, renderer, IMU) for a config."""

    def __init__(self, cfg: DriveConfig) -> None:
        cfg.validate()
        self.cfg = cfg
        self.duration_s = (cfg.frames - 1) / cfg.camera_rate_hz
        self.sensor: SensorModel | None = None
        if cfg.world != "default" or cfg.motion != "vehicle":
            from dynadepth_core.data.synthetic.city import build_randomized

            build_randomized(self, cfg, self.duration_s + 2 * IMU_MARGIN_S)
            return
        style = style_for_seed(cfg.seed, cfg.style_index)
        lane_y, max_lat = ego_lane(style)
        car = VehicleTrajectory(cfg.seed, self.duration_s + 2 * IMU_MARGIN_S, lane_y=lane_y, max_lateral_m=max_lat)
        self.trajectory: Any = SideSlipTrajectory(car, cfg.seed) if cfg.side_slip else car
        self.scene: Scene = generate_scene(
            cfg.seed,
            self.trajectory.x_range(self.duration_s + 1.0),
            cfg.style_index,
            moving_cars=cfg.degrade == "moving-objects",
        )
        self.K = cfg.rig.K(cfg.width, cfg.height)
        self.T_bc = cfg.rig.T_bc()
        self.renderer = Renderer(self.scene, self.K, cfg.width, cfg.height, cfg.supersample)
        self.degrader = Degrader(cfg.degrade, cfg.seed, cfg.width, cfg.height)

    def frame_times(self) -> tuple[np.ndarray, np.ndarray]:
        """Frame stamps (F,) int64 ns and their drive times (F,) float64 s."""
        step = 1e9 / self.cfg.camera_rate_hz
        offs = np.round(np.arange(self.cfg.frames) * step).astype(np.int64)
        return self.cfg.start_ns + offs, offs.astype(np.float64) * 1e-9

    def imu(self) -> ImuSamples:
        """IMU samples from ``IMU_MARGIN_S`` before the first frame to after the last (exact when noise-free)."""
        step = 1e9 / self.cfg.imu_rate_hz
        n0 = int(np.ceil(IMU_MARGIN_S * 1e9 / step))
        n1 = int(np.floor((self.duration_s + IMU_MARGIN_S) * 1e9 / step + 1e-6))
        offs = np.round(np.arange(-n0, n1 + 1) * step).astype(np.int64)
        state = self.trajectory.state(offs.astype(np.float64) * 1e-9)
        if self.cfg.noise_free_imu:
            samples = imu_from_trajectory(state)
        else:
            rng = np.random.default_rng([self.cfg.seed, 31337])
            samples = imu_from_trajectory(
                state,
                self.cfg.rig.imu_noise,
                rng,
                bias_gyro0=rng.normal(0.0, 2e-4, 3),
                bias_accel0=rng.normal(0.0, 0.02, 3),
            )
        return samples._replace(stamps_ns=(offs + self.cfg.start_ns).astype(np.int64))

    def gnss(self) -> tuple[np.ndarray, np.ndarray]:
        """GNSS velocity epochs (G,) int64 ns and measured ENU velocities (G, 3) [m/s] over the IMU span
        (empty without ``cfg.gnss``); deterministic per seed (:mod:`.gnss`)."""
        if self.cfg.gnss is None:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        t = gnss_times(self.cfg.gnss, -IMU_MARGIN_S, self.duration_s + IMU_MARGIN_S)
        v_true = self.trajectory.state(t).v_w
        v = simulate_gnss_velocity(v_true, t, self.cfg.gnss, np.random.default_rng([self.cfg.seed, 4242]))
        return self.cfg.start_ns + np.round(t * 1e9).astype(np.int64), v

    def render_frame(self, index: int, stamp_ns: int, t_s: float) -> Frame:
        """Render frame ``index`` (with the configured degradation applied to the RGB only)."""
        state = self.trajectory.state(np.array([t_s]))
        T_wb = pose_matrix(state, 0)
        rgb, depth = self.renderer.render(T_wb @ self.T_bc, t_s)
        if self.sensor is not None:  # the randomized worlds' camera model
            rgb = self.sensor.apply(index, rgb)
        rgb8 = self.degrader.apply(index, rgb)
        right = None
        if self.cfg.render_right:
            rgb_r, _ = self.renderer.render(T_wb @ self.cfg.rig.T_b_cright(), t_s)
            if self.sensor is not None:
                rgb_r = self.sensor.apply(index + 1_000_000, rgb_r)
            right = self.degrader.apply(index, rgb_r)
        return Frame(index, int(stamp_ns), float(t_s), rgb8, depth.astype(np.float32), T_wb, state, right)

    def frames(self, progress: bool = False, workers: int = 1) -> Iterator[Frame]:
        """Render every frame in order (a :func:`~dynadepth_core.progress.progress_bar` when ``progress``).

        ``workers > 1`` renders in that many forked processes with one torch thread each (frames
        are independent and deterministic, so the output is identical; on a shared 2-core machine
        two single-threaded processes are faster and far more robust than one 2-thread process).
        """
        stamps, times = self.frame_times()
        jobs = [(k, int(stamps[k]), float(times[k])) for k in range(self.cfg.frames)]
        bar = progress_bar(total=len(jobs), desc="synth: rendering", unit="frame", enabled=progress)
        if workers <= 1:
            for job in jobs:
                yield self.render_frame(*job)
                bar.update()
        else:
            ctx = mp.get_context("fork")
            with ctx.Pool(workers, initializer=_worker_init, initargs=(self.cfg,)) as pool:
                for fr in pool.imap(_worker_render, jobs, chunksize=1):
                    yield fr
                    bar.update()
        bar.close()


_WORKER_DRIVE: SyntheticDrive | None = None


def _worker_init(cfg: DriveConfig) -> None:
    global _WORKER_DRIVE
    torch.set_num_threads(1)
    _WORKER_DRIVE = SyntheticDrive(cfg)


def _worker_render(job: tuple[int, int, float]) -> Frame:
    assert _WORKER_DRIVE is not None
    return _WORKER_DRIVE.render_frame(*job)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Float RGB in [0, 1] (H, W, 3) -> uint8 with rounding."""
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def write_bag(
    drive: SyntheticDrive,
    out: Path,
    storage: str = "mcap",
    compressed: str | None = None,
    overwrite: bool = False,
    distro: str = "humble",
    topics: BagTopics = DEFAULT_TOPICS,
    frames_ids: FrameIds = DEFAULT_FRAMES,
    progress: bool = True,
    on_frame: Callable[[Frame], None] | None = None,
    workers: int = 1,
) -> dict[str, int]:
    """Render the drive and write the bag at ``out``. Returns message counts per topic.

    ``on_frame`` (optional callable ``(Frame) -> None``) sees every frame (KITTI writer, preview).
    """
    from dynadepth_core.data import bag_writer as bw

    cfg = drive.cfg
    imu = drive.imu()
    noise = cfg.rig.imu_noise
    # REP 145: covariance of one discrete sample = density^2 * rate; zeros if noise-free is unknown.
    gyro_var = 0.0 if cfg.noise_free_imu else noise.gyro_noise**2 * cfg.imu_rate_hz
    accel_var = 0.0 if cfg.noise_free_imu else noise.accel_noise**2 * cfg.imu_rate_hz
    gyro_cov = np.full(3, max(gyro_var, 1e-12))
    accel_cov = np.full(3, max(accel_var, 1e-12))
    speed_var = cfg.rig.gnss_speed_std_mps**2
    stamps, _ = drive.frame_times()
    t0 = int(min(stamps[0], imu.stamps_ns[0]))
    T_base_imu = np.eye(4)
    with bw.BagWriter(out, storage=storage, distro=distro, overwrite=overwrite) as bag:
        bag.write(
            topics.tf_static,
            bw.TF_MESSAGE,
            t0,
            bw.tf_static_msg(
                [
                    (t0, frames_ids.base, frames_ids.imu, T_base_imu),
                    (t0, frames_ids.base, frames_ids.camera, drive.T_bc),
                ]
            ),
        )
        imu_i = 0
        # GNSS velocity (gnss.py): its own epochs, written in time order with the IMU.
        gnss_ns, gnss_v = drive.gnss()
        gnss_var = np.full(3, cfg.gnss.variance) if cfg.gnss is not None else np.zeros(3)
        gnss_i = 0

        def flush_gnss(until_ns: int) -> None:
            nonlocal gnss_i
            while gnss_i < gnss_ns.size and gnss_ns[gnss_i] <= until_ns:
                s = int(gnss_ns[gnss_i])
                bag.write(
                    topics.gnss_velocity, bw.TWIST_COV, s,
                    bw.gnss_velocity_msg(s, frames_ids.enu, gnss_v[gnss_i], gnss_var),
                )
                gnss_i += 1

        def flush_imu(until_ns: int) -> None:
            nonlocal imu_i
            while imu_i < len(imu.stamps_ns) and imu.stamps_ns[imu_i] <= until_ns:
                s = int(imu.stamps_ns[imu_i])
                bag.write(
                    topics.imu,
                    bw.IMU,
                    s,
                    bw.imu_msg(
                        s, frames_ids.imu, imu.gyro[imu_i], imu.accel[imu_i], gyro_cov=gyro_cov, accel_cov=accel_cov
                    ),
                )
                imu_i += 1

        for fr in drive.frames(progress=progress, workers=workers):
            flush_imu(fr.stamp_ns)
            flush_gnss(fr.stamp_ns)
            s = fr.stamp_ns
            cam = frames_ids.camera
            bag.write(topics.camera_info, bw.CAMERA_INFO, s, bw.camera_info_msg(s, cam, drive.K, cfg.width, cfg.height))
            if compressed:
                bag.write(
                    topics.image_compressed,
                    bw.COMPRESSED_IMAGE,
                    s,
                    bw.compressed_image_msg(s, cam, fr.rgb, fmt=compressed),
                )
            else:
                bag.write(topics.image, bw.IMAGE, s, bw.image_msg(s, cam, fr.rgb))
            bag.write(topics.gt_depth, bw.IMAGE, s, bw.depth_msg(s, cam, fr.depth))
            st = fr.state
            R_wb = st.R_wb[0]
            q = _quat_xyzw(R_wb)
            bag.write(
                topics.gt_odom,
                bw.ODOMETRY,
                s,
                bw.odometry_msg(
                    s,
                    frames_ids.odom,
                    frames_ids.base,
                    st.p_wb[0],
                    q,
                    R_wb.T @ st.v_w[0],
                    st.omega_b[0],
                    pose_cov=np.full(6, 1e-9),
                    twist_cov=np.array([speed_var] * 3 + [1e-8] * 3),
                ),
            )
            if on_frame is not None:
                on_frame(fr)
        flush_imu(int(imu.stamps_ns[-1]))
        flush_gnss(int(imu.stamps_ns[-1]))
        counts = dict(bag.counts)
    return counts


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    from dynadepth_core.geometry.so3 import matrix_to_quat

    return matrix_to_quat(torch.from_numpy(np.ascontiguousarray(R))).numpy()
