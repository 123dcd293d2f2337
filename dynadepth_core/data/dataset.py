"""``BagDataset``: training triplets (k-1, k, k+1) with IMU intervals read from rosbag2 / ROS 1 bags.

Index time (once, in ``__init__``): one pass per bag over everything except the pixels
(:mod:`~dynadepth_core.data.bag_index`), interval checks (IMU gaps, too few samples, dropped
frames; reasons in :attr:`BagDataset.rejected`), the IMU samples of every accepted interval cut with
``slice_interval`` (ends interpolated at the frame times, padded to a fixed N), and their
preintegration, batched, with ``preintegrate_interval`` (paper Sec. 3.2.1), cached as tensors.
``__getitem__`` only reads and decodes the three images (and GT depth) with a bag-time range read
through a reader opened once per process, so memory is bounded and DataLoader workers work.

Each sample is a :class:`~dynadepth_core.data.sample.Sample` (shapes and units there): the three
images, K at the output size, ``T_cb``, the two IMU intervals with their preintegration, the GNSS
speed at the three frames (NaN where the bag has none), the vehicle's forward axis in camera axes
and, with ``with_gt`` and GT in the bags, a :class:`~dynadepth_core.data.sample.GroundTruth`.
"""

from __future__ import annotations

import dataclasses
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from dynadepth_core.data.bag_index import BagStreams, check_intervals, default_pad_to, median_period_ns, read_streams
from dynadepth_core.data.bag_reader import BagReader, header_stamp_ns
from dynadepth_core.data.convert import compressed_to_rgb, depth_msg_to_m, image_msg_to_rgb
from dynadepth_core.data.errors import DatasetError
from dynadepth_core.data.ground_truth import camera_motion_gt, interpolate_odometry, relative_pose
from dynadepth_core.data.mcap_offsets import mcap_files, message_offsets, read_message
from dynadepth_core.data.rig import Rig, load_rig_yaml, rig_from_tf
from dynadepth_core.data.sample import GnssSpeed, GroundTruth, ImuIntervalBatch, Sample
from dynadepth_core.data.schema import DEFAULT_FRAMES, DEFAULT_TOPICS, BagTopics, FrameIds
from dynadepth_core.geometry.camera import resize_intrinsics
from dynadepth_core.geometry.undistort import CameraCalibration, Undistorter, pinhole_K, scaled_to_image
from dynadepth_core.imu.interval import slice_interval, stack_intervals
from dynadepth_core.imu.preintegration import preintegrate_interval
from dynadepth_core.imu.types import ImuInterval, ImuNoise

PathLike = str | os.PathLike[str]
_UNDISTORT = Undistorter()  # remap tables of distorted cameras, built once per calibration


GNSS_MAX_GAP_NS = 500_000_000
"""GNSS speed is interpolated only between epochs at most this far apart [ns]."""


def gnss_speed_at(
    stamps_ns: np.ndarray, v: np.ndarray, var: np.ndarray, at_ns: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """GNSS speed and its variance at ``at_ns`` (F,) from epochs ``stamps_ns`` (G,) with velocities
    ``v`` (G, 3) [m/s] and per-axis variances ``var`` (G, 3): the velocity vector is interpolated
    linearly, its norm is the speed, and the speed variance is ``u^T diag(var) u`` along its
    direction ``u``. NaN where no epoch pair within :data:`GNSS_MAX_GAP_NS` brackets the stamp."""
    f = np.asarray(at_ns, dtype=np.int64)
    speed = np.full(f.shape, np.nan)
    svar = np.full(f.shape, np.nan)
    if stamps_ns.size < 2:
        return speed, svar
    hi = np.clip(np.searchsorted(stamps_ns, f, side="left"), 1, stamps_ns.size - 1)
    lo = hi - 1
    t0, t1 = stamps_ns[lo], stamps_ns[hi]
    ok = (t0 <= f) & (f <= t1) & (t1 - t0 <= GNSS_MAX_GAP_NS) & (t1 > t0)
    w = np.where(ok, (f - t0) / np.maximum(t1 - t0, 1), 0.0)[:, None]
    vi = (1.0 - w) * v[lo] + w * v[hi]
    vv = (1.0 - w) * var[lo] + w * var[hi]
    sp = np.linalg.norm(vi, axis=1)
    u = vi / np.maximum(sp, 1e-9)[:, None]
    sv = np.where(sp > 1e-6, (u * u * vv).sum(axis=1), vv.mean(axis=1))
    speed[ok], svar[ok] = sp[ok], sv[ok]
    return speed, svar


def forward_axis_c(rig: Rig) -> np.ndarray:
    """The vehicle's forward axis (``base_link`` x, REP 103) in camera optical axes (3,).

    Without ``base_link`` in the rig the IMU's x axis is taken (``base_link`` *is* the IMU in the
    synthetic rig and on KITTI's OXTS unit)."""
    if rig.T_base_camera is not None:
        return np.asarray(rig.T_base_camera, dtype=np.float64)[:3, :3].T[:, 0].copy()
    return np.asarray(rig.T_cb, dtype=np.float64)[:3, 0].copy()


@dataclass(frozen=True)
class Rejection:
    """A rejected frame interval [k, k+1] of one bag (stamps: camera clock, ns). With ``frame_stride``
    s > 1, k counts frames of one phase sequence (bag frame p + k s); the stamps say which."""

    bag: str
    k: int
    t0_ns: int
    t1_ns: int
    kind: str
    detail: str


def stride_phases(st: BagStreams, stride: int) -> list[BagStreams]:
    """``st`` as ``stride`` frame sequences, frames p, p+stride, p+2 stride, ... for p < stride (the
    IMU, GT odometry and GNSS streams shared); ``[st]`` for stride 1. Phases with fewer than three
    frames (no triplet) are left out."""
    if stride == 1:
        return [st]
    out = []
    for p in range(stride):
        idx = np.arange(p, st.frame_stamps_ns.size, stride)
        if idx.size >= 3:
            out.append(dataclasses.replace(
                st, frame_stamps_ns=st.frame_stamps_ns[idx], frame_bag_ns=st.frame_bag_ns[idx],
                depth_bag_ns=st.depth_bag_ns[idx],
            ))
    return out


def resize_K(K: np.ndarray, size_from: tuple[int, int], size_to: tuple[int, int]) -> np.ndarray:
    """Intrinsics ``K (3, 3)`` of an ``(h0, w0)`` image for the image resized to ``(h1, w1)``.

    Pixel centres map as in ``cv2.resize`` (``geometry.camera.resize_intrinsics``, half-pixel):
    ``fx1 = fx0 sx`` and ``cx1 = (cx0 + 0.5) sx - 0.5`` (likewise y).
    """
    k = torch.from_numpy(np.asarray(K, dtype=np.float64).copy())
    return resize_intrinsics(k, tuple(size_from), tuple(size_to)).numpy()  # type: ignore[arg-type]


@dataclass
class _BagEntry:
    path: str
    image_topic: str
    image_type: str
    depth_topic: str | None
    frame_stamps_ns: np.ndarray
    frame_bag_ns: np.ndarray
    depth_bag_ns: np.ndarray
    K: np.ndarray
    T_cb: np.ndarray
    interval_row: np.ndarray  # (F-1,) row into the cached IMU/preintegration tensors, -1 rejected
    gt: dict[str, np.ndarray] | None
    gnss_speed: np.ndarray  # (F,) [m/s] at the frame stamps, NaN where unknown
    gnss_speed_var: np.ndarray  # (F,) [(m/s)^2]
    fwd_c: np.ndarray  # (3,) base_link x axis in camera axes
    # uncompressed mcap: (F, 2) [file index, record offset] of each frame's image / GT depth (-1: unknown)
    mcap_paths: list[str] | None = None
    image_loc: np.ndarray | None = None
    depth_loc: np.ndarray | None = None
    depth_type: str = "sensor_msgs/msg/Image"
    calibration: CameraCalibration | None = None  # set for a distorted camera: images undistorted on decode


class BagDataset(Dataset[Sample]):
    """Triplets from one or many bags as :class:`~dynadepth_core.data.sample.Sample` records.

    Args:
        bags: bag path(s): rosbag2 directories, ``.mcap``/``.db3`` files or ROS 1 ``.bag`` files.
        height, width: output image size (pixels); K is scaled to it.
        topics: topic names (``BagTopics``); the colour stream is ``image`` or ``image_compressed``.
        rig: a :class:`Rig`, a rig YAML path, or None to read ``/tf_static`` of each bag.
        time_offset_ns: camera-IMU clock offset, ``t_imu = t_cam + offset``; None: the rig's (0).
        max_imu_gap_s: reject intervals with a gap between IMU samples longer than this.
        max_imu_samples: pad length N of the IMU intervals; default from the rates (1.5 frame
            periods of samples + 2). Intervals holding more are rejected.
        with_gt: add the :class:`GroundTruth` part when the bags hold GT depth / odometry.
        frames: frame ids for the tf lookups.
        min_imu_samples: minimum samples strictly inside an interval; default half the expected.
        K: intrinsics at the bags' image size, when the bags have no CameraInfo.
        noise: IMU noise densities for the preintegration covariance (default ``ImuNoise()``).
        dtype: float dtype of the non-image outputs (K, T_cb, IMU, preintegration, GT).
        default_typestore: typestore for bags without embedded message definitions.
        progress: show a tqdm bar while indexing (long bags).
        frame_stride: triplets of every ``frame_stride``-th frame, (k-s, k, k+s), with the IMU of the
            whole span between them: more parallax on slow platforms (a drone or a handheld camera
            moves ~0.1 m per 10 Hz frame). Each bag becomes ``s`` frame sequences, one per phase
            (frames p, p+s, p+2s, ...), each its own ``bag_index``; 1 = consecutive frames.
    """

    def __init__(
        self,
        bags: PathLike | Sequence[PathLike],
        height: int,
        width: int,
        topics: BagTopics = DEFAULT_TOPICS,
        rig: Rig | PathLike | None = None,
        time_offset_ns: int | None = None,
        max_imu_gap_s: float = 0.05,
        max_imu_samples: int | None = None,
        with_gt: bool = True,
        frames: FrameIds = DEFAULT_FRAMES,
        min_imu_samples: int | None = None,
        K: np.ndarray | None = None,
        noise: ImuNoise | None = None,
        dtype: torch.dtype = torch.float32,
        default_typestore: str | None = None,
        progress: bool = False,
        frame_stride: int = 1,
    ) -> None:
        paths = [bags] if isinstance(bags, str | os.PathLike) else list(bags)
        if not paths:
            raise DatasetError("BagDataset needs at least one bag path")
        if int(frame_stride) != frame_stride or frame_stride < 1:
            raise DatasetError(f"frame_stride must be a whole number >= 1, got {frame_stride!r}")
        self.frame_stride = int(frame_stride)
        if height <= 0 or width <= 0:
            raise DatasetError(f"image size must be positive, got height={height}, width={width}")
        self.height, self.width = int(height), int(width)
        self.topics, self.frames, self.dtype = topics, frames, dtype
        self.with_gt = with_gt
        self.max_imu_gap_s = float(max_imu_gap_s)
        self._default_typestore = default_typestore
        rig_obj = load_rig_yaml(rig) if isinstance(rig, str | os.PathLike) else rig
        self.notes: list[str] = []
        streams = []
        for p in paths:
            with BagReader(p, default_typestore=default_typestore) as reader:
                streams.extend(stride_phases(read_streams(reader, topics, progress=progress), self.frame_stride))
        self.pad_to = int(max_imu_samples) if max_imu_samples is not None else max(
            default_pad_to(median_period_ns(s.frame_stamps_ns), median_period_ns(s.imu_stamps_ns)) for s in streams
        )
        self.rejected: list[Rejection] = []
        self.rejected_triplets: list[tuple[str, int, str]] = []
        intervals: list[ImuInterval] = []
        self._entries: list[_BagEntry] = []
        samples: list[tuple[int, int]] = []
        for b, st in enumerate(streams):
            n_rejected = len(self.rejected)
            entry, ivs = self._index_bag(st, rig_obj, time_offset_ns, min_imu_samples, K, len(intervals))
            intervals.extend(ivs)
            self._entries.append(entry)
            row = entry.interval_row
            kinds = {r.k: r.kind for r in self.rejected[n_rejected:]}
            for k in range(1, entry.frame_stamps_ns.size - 1):
                if row[k - 1] >= 0 and row[k] >= 0:
                    samples.append((b, k))
                else:
                    why = "; ".join(f"interval [{j}, {j + 1}]: {kinds[j]}" for j in (k - 1, k) if j in kinds)
                    self.rejected_triplets.append((st.path, k, why))
        if not samples:
            raise DatasetError(
                f"no usable triplet in {', '.join(map(str, paths))}: {self.rejection_summary() or 'too few frames'}"
                " (check the IMU topic, max_imu_gap_s and the camera-IMU time offset)"
            )
        self._samples = np.array(samples, dtype=np.int64)
        self._cache_preintegration(intervals, noise)
        self._has_depth = with_gt and any(e.depth_topic is not None for e in self._entries)
        self._has_odom = with_gt and any(e.gt is not None for e in self._entries)
        self._readers: dict[int, BagReader] = {}
        self._fds: dict[tuple[int, int], int] = {}
        self._reader_pid = -1

    # ------------------------------------------------------------------ index
    def _index_bag(
        self, st: BagStreams, rig: Rig | None, time_offset_ns: int | None, min_imu_samples: int | None,
        K: np.ndarray | None, row0: int,
    ) -> tuple[_BagEntry, list[ImuInterval]]:
        if st.imu_stamps_ns.size < 2:
            raise DatasetError(f"bag {st.path} has no IMU stream on {self.topics.imu}: set BagTopics(imu=...)")
        if st.K is not None:
            k_raw = st.K
            k_size = st.K_size if st.K_size and st.K_size[0] > 0 else st.image_size
        elif K is not None:
            k_raw, k_size = np.asarray(K, dtype=np.float64), st.image_size
        else:
            raise DatasetError(
                f"bag {st.path} has no {self.topics.camera_info}: pass K= (intrinsics at the bag's image size)"
            )
        if not k_size or not k_size[0]:
            k_size = self._decode_size(st)
        distorted = st.calibration if st.calibration is not None and st.calibration.distorted else None
        if distorted is not None:  # K of the pinhole image _decode_rgb undistorts to (geometry/undistort.py)
            img_h, img_w = st.image_size if st.image_size[0] else self._decode_size(st)
            k_raw, k_size = pinhole_K(scaled_to_image(distorted, (img_w, img_h))), (img_h, img_w)
        bag_rig = rig if rig is not None else self._rig_from_bag(st)
        offset = bag_rig.time_offset_ns if time_offset_ns is None else int(time_offset_ns)
        checks = check_intervals(
            st.frame_stamps_ns, st.imu_stamps_ns, offset, self.max_imu_gap_s, min_imu_samples, self.pad_to
        )
        row = np.full(max(st.frame_stamps_ns.size - 1, 0), -1, dtype=np.int64)
        ivs = []
        s = st.imu_stamps_ns
        for c in checks:
            if not c.ok:
                self.rejected.append(Rejection(st.path, c.k, c.t0_ns - offset, c.t1_ns - offset, c.kind, c.detail))
                continue
            # a local window (one sample beyond each end) keeps slicing O(samples in the interval)
            lo = max(int(np.searchsorted(s, c.t0_ns, side="right")) - 1, 0)
            hi = min(int(np.searchsorted(s, c.t1_ns, side="left")) + 1, s.size)
            ivs.append(
                slice_interval(s[lo:hi], st.imu_gyro[lo:hi], st.imu_accel[lo:hi], c.t0_ns, c.t1_ns, pad_to=self.pad_to)
            )
            row[c.k] = row0 + len(ivs) - 1
        gt = self._gt_for_bag(st, bag_rig) if self.with_gt else None
        speed, speed_var = gnss_speed_at(st.gnss_stamps_ns, st.gnss_v, st.gnss_var, st.frame_stamps_ns + offset)
        entry = _BagEntry(
            path=st.path, image_topic=st.image_topic, image_type=st.image_type, depth_topic=st.depth_topic,
            frame_stamps_ns=st.frame_stamps_ns, frame_bag_ns=st.frame_bag_ns, depth_bag_ns=st.depth_bag_ns,
            K=resize_K(k_raw, k_size, (self.height, self.width)), T_cb=bag_rig.T_cb, interval_row=row, gt=gt,
            gnss_speed=speed, gnss_speed_var=speed_var, fwd_c=forward_axis_c(bag_rig),
        )
        entry.calibration = distorted
        self._locate_in_mcap(entry, st)
        return entry, ivs

    def _locate_in_mcap(self, entry: _BagEntry, st: BagStreams) -> None:
        """Record file offsets of the frames for direct reads (uncompressed mcap only)."""
        topics = {entry.image_topic} | ({entry.depth_topic} if entry.depth_topic else set())
        try:
            offsets = message_offsets(Path(entry.path), topics)
        except (OSError, ValueError, struct.error):
            offsets = None
        files = mcap_files(Path(entry.path))
        if offsets is None or files is None:
            return

        def locate(topic: str | None, bag_ns: np.ndarray) -> np.ndarray:
            table = offsets.get(topic, {}) if topic else {}
            return np.array([table.get(int(t), (-1, -1)) for t in bag_ns], dtype=np.int64).reshape(-1, 2)

        entry.mcap_paths = [str(f) for f in files]
        entry.image_loc = locate(entry.image_topic, entry.frame_bag_ns)
        entry.depth_loc = locate(entry.depth_topic, entry.depth_bag_ns)
        if entry.depth_topic:
            entry.depth_type = st.topics[entry.depth_topic][0]

    def _rig_from_bag(self, st: BagStreams) -> Rig:
        if not st.tf:
            raise DatasetError(
                f"bag {st.path} has no {self.topics.tf_static}: pass rig= a rig YAML (e.g. config/rig_synthetic.yaml)"
            )
        return rig_from_tf(st.tf, self.frames)

    def _decode_size(self, st: BagStreams) -> tuple[int, int]:
        with BagReader(st.path, default_typestore=self._default_typestore) as reader:
            for _, _, msgtype, raw in reader.raw_messages([st.image_topic]):
                return self._decode_rgb(reader.deserialize(raw, msgtype), msgtype).shape[:2]  # type: ignore[return-value]
        raise DatasetError(f"bag {st.path} has no image on {st.image_topic}")

    def _gt_for_bag(self, st: BagStreams, rig: Rig) -> dict[str, np.ndarray] | None:
        if st.odom_stamps_ns.size == 0:
            return None
        t_base_cam, t_base_imu = rig.T_base_camera, rig.T_base_imu
        if (t_base_cam is None or t_base_imu is None) and st.tf:
            tf_rig = rig_from_tf(st.tf, self.frames)
            t_base_cam, t_base_imu = tf_rig.T_base_camera, tf_rig.T_base_imu
        if t_base_cam is None or t_base_imu is None:
            self.notes.append(f"{st.path}: rig has no base_link transforms, GT motion left NaN")
            return None
        pose, v_lin, v_ang = interpolate_odometry(
            st.odom_stamps_ns, st.T_odom_base, st.odom_v_lin, st.odom_v_ang, st.frame_stamps_ns
        )
        return camera_motion_gt(pose, v_lin, v_ang, t_base_cam, t_base_imu)

    def _cache_preintegration(self, intervals: list[ImuInterval], noise: ImuNoise | None, chunk: int = 4096) -> None:
        """Every accepted interval's samples and preintegration as one (M, ...) :class:`ImuIntervalBatch`."""
        batch = stack_intervals(intervals)
        pre_fields = ("delta_R", "alpha", "beta", "dt", "cov")
        parts: dict[str, list[torch.Tensor]] = {f: [] for f in pre_fields}
        for i in range(0, batch.stamps_ns.shape[0], chunk):
            sub = ImuInterval(*(x[i : i + chunk] for x in (batch.stamps_ns, batch.gyro, batch.accel, batch.mask)))
            pre = preintegrate_interval(sub, noise=noise)
            for f in pre_fields:
                parts[f].append(getattr(pre, f))
        pre_cat = {f: torch.cat(v).to(self.dtype) for f, v in parts.items()}
        self._intervals = ImuIntervalBatch(
            batch.stamps_ns, batch.gyro.to(self.dtype), batch.accel.to(self.dtype), batch.mask,
            pre_cat["delta_R"], pre_cat["alpha"], pre_cat["beta"], pre_cat["dt"], pre_cat["cov"],
        )

    def _interval(self, row: int) -> ImuIntervalBatch:
        """The cached interval of row ``row`` (views into the cache)."""
        c = self._intervals
        return ImuIntervalBatch(
            c.stamps_ns[row], c.gyro[row], c.accel[row], c.mask[row], c.delta_R[row], c.alpha[row], c.beta[row],
            c.dt[row], c.cov[row],
        )

    # ------------------------------------------------------------------ reporting
    def rejection_counts(self) -> dict[str, int]:
        """``{reason: number of rejected intervals}``."""
        out: dict[str, int] = {}
        for r in self.rejected:
            out[r.kind] = out.get(r.kind, 0) + 1
        return out

    def rejection_summary(self) -> str:
        """One line: rejected intervals per reason and the triplets they cost."""
        counts = self.rejection_counts()
        if not counts:
            return ""
        parts = ", ".join(f"{n} x {kind}" for kind, n in sorted(counts.items()))
        return f"rejected {len(self.rejected)} intervals ({parts}), {len(self.rejected_triplets)} triplets"

    # ------------------------------------------------------------------ samples
    def __len__(self) -> int:
        return int(self._samples.shape[0])

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_readers"] = {}  # open files are not picklable; each worker opens its own
        state["_fds"] = {}
        return state

    def _reader(self, b: int) -> BagReader:
        if self._reader_pid != os.getpid():  # forked DataLoader worker: do not share file handles
            self._readers, self._fds, self._reader_pid = {}, {}, os.getpid()
        if b not in self._readers:
            self._readers[b] = BagReader(self._entries[b].path, default_typestore=self._default_typestore).open()
        return self._readers[b]

    def _fd(self, b: int, file_index: int) -> int:
        self._reader(b)  # resets the per-process handles after a fork
        key = (b, file_index)
        if key not in self._fds:
            paths = self._entries[b].mcap_paths
            assert paths is not None
            self._fds[key] = os.open(paths[file_index], os.O_RDONLY)
        return self._fds[key]

    def close(self) -> None:
        """Close the bag files this process opened (reopened on the next access)."""
        if self._reader_pid == os.getpid():
            for reader in self._readers.values():
                reader.close()
            for fd in self._fds.values():
                os.close(fd)
        self._readers, self._fds = {}, {}

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: nothing left to release
            pass

    def _direct_read(self, b: int, ks: Sequence[int], k_mid: int) -> tuple[list[Any], Any] | None:
        """Decoded image messages of ``ks`` and the depth message of ``k_mid`` by file offset, or None."""
        e = self._entries[b]
        if e.image_loc is None or e.depth_loc is None or e.mcap_paths is None:
            return None
        n_files = len(e.mcap_paths)
        if not all(0 <= int(e.image_loc[k, 0]) < n_files for k in ks):
            return None
        reader = self._reader(b)
        msgs = []
        for k in ks:
            fi, off = (int(x) for x in e.image_loc[k])
            raw = read_message(self._fd(b, fi), off, int(e.frame_bag_ns[k])) if fi >= 0 else None
            if raw is None:
                return None
            msgs.append(reader.deserialize(raw, e.image_type))
        depth_msg = None
        if self._has_depth and e.depth_topic is not None and e.depth_bag_ns[k_mid] >= 0:
            fi, off = (int(x) for x in e.depth_loc[k_mid])
            raw = read_message(self._fd(b, fi), off, int(e.depth_bag_ns[k_mid])) if 0 <= fi < n_files else None
            if raw is None:
                return None
            depth_msg = reader.deserialize(raw, e.depth_type)
        return msgs, depth_msg

    @staticmethod
    def _decode_rgb(msg: Any, msgtype: str, calibration: CameraCalibration | None = None) -> np.ndarray:
        rgb = compressed_to_rgb(msg) if msgtype.endswith("CompressedImage") else image_msg_to_rgb(msg)
        return rgb if calibration is None else _UNDISTORT(rgb, calibration)[0]

    def _resize(self, img: np.ndarray, nearest: bool = False) -> np.ndarray:
        import cv2

        if img.shape[:2] == (self.height, self.width):
            return img
        if nearest:
            interp = cv2.INTER_NEAREST
        else:
            interp = cv2.INTER_AREA if img.shape[0] > self.height else cv2.INTER_LINEAR
        return cv2.resize(img, (self.width, self.height), interpolation=interp)

    def _read_frames(self, b: int, ks: Sequence[int]) -> tuple[list[np.ndarray], np.ndarray | None]:
        """RGB of frames ``ks`` (resized) and the GT depth of the middle one (None if absent)."""
        e = self._entries[b]
        want = {int(e.frame_stamps_ns[k]): i for i, k in enumerate(ks)}
        k_mid = ks[len(ks) // 2]
        direct = self._direct_read(b, ks, k_mid)
        if direct is not None:
            img_msgs, dmsg = direct
            if all(header_stamp_ns(m, 0) == int(e.frame_stamps_ns[k]) for m, k in zip(img_msgs, ks)):
                rgb_direct = [self._resize(self._decode_rgb(m, e.image_type, e.calibration)) for m in img_msgs]
                return rgb_direct, (None if dmsg is None else self._resize(depth_msg_to_m(dmsg), nearest=True))
        bag_times = [int(e.frame_bag_ns[k]) for k in ks]
        topics = [e.image_topic]
        if self._has_depth and e.depth_topic is not None and e.depth_bag_ns[k_mid] >= 0:
            topics.append(e.depth_topic)
            bag_times.append(int(e.depth_bag_ns[k_mid]))
        rgb: list[np.ndarray | None] = [None] * len(ks)
        depth: np.ndarray | None = None
        reader = self._reader(b)
        for topic, bag_ns, msgtype, raw in reader.raw_messages(topics, min(bag_times), max(bag_times) + 1):
            if topic != e.image_topic and bag_ns != bag_times[-1]:
                continue  # a depth image of another frame: skip without decoding
            msg = reader.deserialize(raw, msgtype)
            i = want.get(header_stamp_ns(msg, bag_ns))
            if i is None:
                continue
            if topic == e.image_topic:
                rgb[i] = self._resize(self._decode_rgb(msg, msgtype, e.calibration))
            elif ks[i] == k_mid:
                depth = self._resize(depth_msg_to_m(msg), nearest=True)
        missing = [ks[i] for i, x in enumerate(rgb) if x is None]
        if missing:
            raise DatasetError(f"bag {e.path}: image(s) of frame(s) {missing} could not be read back (bag changed?)")
        return [x for x in rgb if x is not None], depth

    def __getitem__(self, index: int) -> Sample:
        return self.sample(index)

    def sample(self, index: int, uint8_images: bool = False) -> Sample:
        """Sample ``index``; ``uint8_images``: ``images`` as the decoded uint8 (0-255) instead of float
        in [0, 1] (what :class:`~dynadepth_core.training.data.CachedDataset` stores: no float copy made)."""
        b, k = (int(x) for x in self._samples[index])
        e = self._entries[b]
        ks = [k - 1, k, k + 1]
        rgb, depth = self._read_frames(b, ks)
        # channel-first in uint8, then float in numpy: single-threaded and cache friendly (torch's
        # intra-op threads only add contention inside a data-loading call)
        chw = np.ascontiguousarray(np.stack(rgb).transpose(0, 3, 1, 2))
        if uint8_images:
            images = torch.from_numpy(chw)
        else:
            f32 = chw.astype(np.float32)
            images = torch.from_numpy(np.divide(f32, np.float32(255.0), out=f32))
        return Sample(
            images=images,
            K=torch.from_numpy(e.K).to(self.dtype),
            T_cb=torch.from_numpy(e.T_cb).to(self.dtype),
            fwd_c=torch.from_numpy(e.fwd_c).to(self.dtype),
            stamps_ns=torch.from_numpy(e.frame_stamps_ns[ks].copy()),
            frame_index=torch.tensor(ks, dtype=torch.int64),
            bag_index=torch.tensor(b, dtype=torch.int64),
            prev=self._interval(e.interval_row[k - 1]),
            next=self._interval(e.interval_row[k]),
            gnss=GnssSpeed(
                torch.from_numpy(e.gnss_speed[ks].copy()).to(self.dtype),
                torch.from_numpy(e.gnss_speed_var[ks].copy()).to(self.dtype),
            ),
            gt=self._ground_truth(e, k, depth),
        )

    def _ground_truth(self, e: _BagEntry, k: int, depth: np.ndarray | None) -> GroundTruth | None:
        """GT depth of frame k and GT motion around it (NaN where this bag lacks what others have)."""
        if not (self._has_depth or self._has_odom):
            return None
        gt_depth = None
        if self._has_depth:
            nan = np.full((self.height, self.width), np.nan, dtype=np.float32)
            gt_depth = torch.from_numpy(depth if depth is not None else nan)[None].contiguous()
        if not self._has_odom:
            return GroundTruth(depth=gt_depth)
        if e.gt is not None:
            t_ck = e.gt["T_odom_c"][k]
            poses = (relative_pose(t_ck, e.gt["T_odom_c"][k - 1]), relative_pose(t_ck, e.gt["T_odom_c"][k + 1]))
            v_ck, g_ck = e.gt["v_c"][k], e.gt["g_c"][k]
        else:
            poses = (np.full((4, 4), np.nan), np.full((4, 4), np.nan))
            v_ck = g_ck = np.full(3, np.nan)
        return GroundTruth(
            depth=gt_depth,
            T_ck_ckm1=torch.from_numpy(poses[0]).to(self.dtype),
            T_ck_ck1=torch.from_numpy(poses[1]).to(self.dtype),
            v_ck=torch.from_numpy(np.asarray(v_ck)).to(self.dtype),
            g_ck=torch.from_numpy(np.asarray(g_ck)).to(self.dtype),
        )

    def sample_info(self, index: int) -> tuple[str, int]:
        """``(bag path, k)`` of sample ``index`` (k = middle frame; of its phase sequence with ``frame_stride`` > 1)."""
        b, k = (int(x) for x in self._samples[index])
        return self._entries[b].path, k

    @property
    def bags_without_gnss(self) -> list[str]:
        """Bags with no usable GNSS speed at any frame (``/gnss/velocity`` missing or out of span)."""
        return [e.path for e in self._entries if not np.isfinite(e.gnss_speed).any()]

    def mean_gnss_step_c(self) -> np.ndarray | None:
        """(3,) [m] mean over the samples of the GNSS step ``speed * dt`` along each bag's forward axis in
        camera axes: the sensor-only expectation of the pose net's ``T_{k-1,k}`` translation (the
        translation-head initialisation, ``method.pose_trans_init``). None when no bag has GNSS speed."""
        total, count = np.zeros(3), 0
        for b, k in self._samples:
            e = self._entries[int(b)]
            speed = e.gnss_speed[int(k) - 1 : int(k) + 1]
            if not np.isfinite(speed).all():
                continue
            dt = 1e-9 * float(e.frame_stamps_ns[int(k)] - e.frame_stamps_ns[int(k) - 1])
            total += float(speed.mean()) * dt * e.fwd_c
            count += 1
        return total / count if count else None

    @property
    def bags(self) -> list[Path]:
        """The bag paths, in ``bag_index`` order."""
        return [Path(e.path) for e in self._entries]
