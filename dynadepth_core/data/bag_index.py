"""One pass over a bag: frame stamps, the IMU stream, intrinsics, tf, GT odometry; interval checks.

Used by :class:`~dynadepth_core.data.dataset.BagDataset` (index time) and ``dynadepth inspect``.
Images are *not* kept: for each frame only its header stamp and bag time are stored, so the
dataset can fetch it later with a bag-time range read (memory stays bounded on long bags).

Interval checks (DESIGN.md section 6, pitfall 6: interpolate, reject only real gaps): the frame
interval [t_k, t_k+1] (IMU clock, ``t_imu = t_cam + time_offset_ns``) is accepted when the IMU
stream has a sample at or before t_k and at or after t_k+1, no gap between consecutive samples
over that span exceeds ``max_imu_gap_s``, and at least ``min_imu_samples`` samples lie strictly
inside. (The original DynaDepth dropped intervals with fewer than 11 samples or a > 5 ms jump.)
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dynadepth_core.data.bag_reader import BagReader, header_stamp_ns
from dynadepth_core.data.convert import (
    camera_info_calibration,
    camera_info_K,
    camera_info_size,
    gnss_velocity_msg_arrays,
    imu_msg_arrays,
    odometry_msg_arrays,
    tf_static_to_transforms,
)
from dynadepth_core.data.errors import BagError
from dynadepth_core.data.schema import DEFAULT_TOPICS, BagTopics
from dynadepth_core.geometry.undistort import CameraCalibration

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/Image")
COMPRESSED_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage")


@dataclass
class IntervalCheck:
    """Verdict on one frame interval [k, k+1]. ``kind`` is ``"ok"`` or a short rejection reason."""

    k: int
    t0_ns: int
    t1_ns: int
    n_inside: int
    max_gap_s: float
    kind: str
    detail: str = ""

    @property
    def ok(self) -> bool:
        """True when the interval is usable."""
        return self.kind == "ok"


@dataclass
class BagStreams:
    """What one pass over a bag collected (all stamps int64 ns, header stamps).

    frame_stamps_ns (F,) camera clock, sorted; frame_bag_ns (F,) their bag times; image_topic /
    image_type the colour stream used; depth_bag_ns (F,) bag time of the GT depth with the same
    stamp (-1 if none); imu_stamps_ns (M,), imu_gyro (M, 3), imu_accel (M, 3) sorted; K (3, 3) and
    K_size (h, w) from the first CameraInfo (None if absent); tf the static transforms;
    odom_stamps_ns (P,), T_odom_base (P, 4, 4), odom_v_lin (P, 3), odom_v_ang (P, 3) in base axes;
    gnss_stamps_ns (G,), gnss_v (G, 3) [m/s] ENU, gnss_var (G, 3) [(m/s)^2] of the GNSS velocity topic
    (empty when the bag has none).
    """

    path: str
    topics: dict[str, tuple[str, int]]
    image_topic: str
    image_type: str
    frame_stamps_ns: np.ndarray
    frame_bag_ns: np.ndarray
    image_size: tuple[int, int]
    depth_topic: str | None
    depth_bag_ns: np.ndarray
    imu_stamps_ns: np.ndarray
    imu_gyro: np.ndarray
    imu_accel: np.ndarray
    K: np.ndarray | None
    K_size: tuple[int, int] | None
    tf: list[tuple[str, str, np.ndarray]]
    odom_stamps_ns: np.ndarray
    T_odom_base: np.ndarray
    odom_v_lin: np.ndarray
    odom_v_ang: np.ndarray
    damage: str | None = None
    notes: list[str] = field(default_factory=list)
    gnss_stamps_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    gnss_v: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    gnss_var: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    bag_times_ns: dict[str, np.ndarray] = field(default_factory=dict)
    calibration: CameraCalibration | None = None  # the first CameraInfo's K, D, P (distorted cameras)


def _pick_image_topic(topics: dict[str, tuple[str, int]], names: BagTopics, path: str) -> tuple[str, str]:
    for name in (names.image, names.image_compressed):
        if name in topics:
            return name, topics[name][0]
    images = [t for t, (ty, _) in topics.items() if ty in IMAGE_TYPES + COMPRESSED_TYPES]
    raise BagError(
        f"bag {path} has neither {names.image} nor {names.image_compressed}; image topics there: "
        f"{', '.join(images) or 'none'} (set BagTopics(image=...) / --image-topic)"
    )


def check_topic_types(
    topics: dict[str, tuple[str, int]], expected: dict[str, tuple[str, ...]], bag: str
) -> None:
    """Raise :class:`BagError` if a present topic has a type other than expected.

    ``expected``: topic -> accepted full type names or bare type names (``"Imu"`` accepts
    ``sensor_msgs/msg/Imu`` and ROS 1 ``sensor_msgs/Imu``). Absent topics are not checked here.
    """
    for topic, accepted in expected.items():
        if topic not in topics:
            continue
        msgtype = topics[topic][0]
        if msgtype in accepted or msgtype.rsplit("/", 1)[-1] in accepted:
            continue
        raise BagError(
            f"topic {topic} in bag {bag} has type {msgtype}, expected {' or '.join(accepted)}: "
            "the bag uses other topic names (set the topic options, e.g. --imu-topic) or is not a camera+IMU bag"
        )


def read_streams(
    reader: BagReader, names: BagTopics = DEFAULT_TOPICS, tolerate_damage: bool = False, progress: bool = False
) -> BagStreams:
    """Read everything but the pixels from ``reader`` in one pass (see :class:`BagStreams`).

    A bag that is truncated or damaged mid-way raises :class:`BagError` naming where reading
    stopped, unless ``tolerate_damage`` (``inspect``): then what was read is returned with ``damage``.
    ``progress`` shows a tqdm bar over the messages read.
    """
    from dynadepth_core.progress import progress_bar

    topics = reader.topics()
    image_topic, image_type = _pick_image_topic(topics, names, reader.name)
    wanted = [image_topic] + [
        t for t in (names.camera_info, names.imu, names.tf_static, names.gt_depth, names.gt_odom, names.gnss_velocity)
        if t in topics
    ]
    check_topic_types(topics, {
        image_topic: IMAGE_TYPES + COMPRESSED_TYPES,
        names.camera_info: ("CameraInfo",),
        names.imu: ("Imu",),
        names.tf_static: ("TFMessage",),
        names.gt_depth: IMAGE_TYPES,
        names.gt_odom: ("Odometry",),
        names.gnss_velocity: ("TwistWithCovarianceStamped",),
    }, reader.name)
    frames: list[tuple[int, int]] = []
    depth: dict[int, int] = {}
    imu: list[tuple[int, np.ndarray, np.ndarray]] = []
    odom: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
    gnss: list[tuple[int, np.ndarray, np.ndarray]] = []
    tf: list[tuple[str, str, np.ndarray]] = []
    K: np.ndarray | None = None
    K_size: tuple[int, int] | None = None
    calibration: CameraCalibration | None = None
    image_size = (0, 0)
    damage: str | None = None
    count, last_bag_ns = 0, None
    bag_times: dict[str, list[int]] = {t: [] for t in wanted}
    bar = progress_bar(total=sum(topics[t][1] for t in wanted), desc=f"indexing {reader.name}", unit="msg",
                       enabled=progress, mininterval=1.0)
    try:
        for topic, bag_ns, msgtype, raw in reader.raw_messages(wanted):
            bar.update()
            msg: Any = reader.deserialize(raw, msgtype)
            count, last_bag_ns = count + 1, bag_ns
            bag_times[topic].append(bag_ns)
            if topic == image_topic:
                frames.append((header_stamp_ns(msg, bag_ns), bag_ns))
                if not image_size[0] and msgtype in IMAGE_TYPES:
                    image_size = (int(msg.height), int(msg.width))
            elif topic == names.imu:
                stamp, gyro, accel = imu_msg_arrays(msg)
                imu.append((stamp, gyro, accel))
            elif topic == names.gt_depth:
                depth[header_stamp_ns(msg, bag_ns)] = bag_ns
            elif topic == names.gt_odom:
                odom.append(odometry_msg_arrays(msg))
            elif topic == names.gnss_velocity:
                gnss.append(gnss_velocity_msg_arrays(msg))
            elif topic == names.camera_info and K is None:
                K, K_size = camera_info_K(msg), camera_info_size(msg)
                calibration = camera_info_calibration(msg)
            elif topic == names.tf_static:
                tf.extend(tf_static_to_transforms(msg))
    except BagError as err:
        where = f"after {count} messages (last good bag time {last_bag_ns} ns)"
        if not tolerate_damage:
            raise BagError(f"{err}; {where}. Re-record or repair the bag (e.g. `mcap recover`)") from err
        damage = f"{err} -- {where}"
    finally:
        bar.close()
    frames.sort()
    f_stamps = np.array([f[0] for f in frames], dtype=np.int64)
    f_bag = np.array([f[1] for f in frames], dtype=np.int64)
    imu.sort(key=lambda x: x[0])
    odom.sort(key=lambda x: x[0])
    gnss.sort(key=lambda x: x[0])
    streams = BagStreams(
        path=reader.name,
        topics=topics,
        image_topic=image_topic,
        image_type=image_type,
        frame_stamps_ns=f_stamps,
        frame_bag_ns=f_bag,
        image_size=image_size,
        depth_topic=names.gt_depth if names.gt_depth in topics else None,
        depth_bag_ns=np.array([depth.get(int(s), -1) for s in f_stamps], dtype=np.int64),
        imu_stamps_ns=np.array([x[0] for x in imu], dtype=np.int64),
        imu_gyro=np.array([x[1] for x in imu], dtype=np.float64).reshape(-1, 3),
        imu_accel=np.array([x[2] for x in imu], dtype=np.float64).reshape(-1, 3),
        K=K,
        K_size=K_size,
        calibration=calibration,
        tf=tf,
        odom_stamps_ns=np.array([x[0] for x in odom], dtype=np.int64),
        T_odom_base=np.array([x[1] for x in odom], dtype=np.float64).reshape(-1, 4, 4),
        odom_v_lin=np.array([x[2] for x in odom], dtype=np.float64).reshape(-1, 3),
        odom_v_ang=np.array([x[3] for x in odom], dtype=np.float64).reshape(-1, 3),
        damage=damage,
        gnss_stamps_ns=np.array([x[0] for x in gnss], dtype=np.int64),
        gnss_v=np.array([x[1] for x in gnss], dtype=np.float64).reshape(-1, 3),
        gnss_var=np.array([x[2] for x in gnss], dtype=np.float64).reshape(-1, 3),
        bag_times_ns={t: np.sort(np.array(v, dtype=np.int64)) for t, v in bag_times.items()},
    )
    if np.unique(f_stamps).size != f_stamps.size:
        streams.notes.append(f"{f_stamps.size - np.unique(f_stamps).size} duplicate image stamps")
    return streams


def median_period_ns(stamps_ns: np.ndarray) -> float:
    """Median spacing of sorted stamps in ns (NaN with fewer than two distinct stamps)."""
    d = np.diff(stamps_ns)
    d = d[d > 0]
    return float(np.median(d)) if d.size else float("nan")


def default_min_imu_samples(frame_period_ns: float, imu_period_ns: float) -> int:
    """Half the samples a frame interval should hold strictly inside, at least 1."""
    if not (np.isfinite(frame_period_ns) and np.isfinite(imu_period_ns)):
        return 1
    return max(1, int(0.5 * (frame_period_ns / imu_period_ns - 1)))


def default_pad_to(frame_period_ns: float, imu_period_ns: float) -> int:
    """Padded interval length N: 1.5 frame periods of samples plus the two interpolated ends."""
    if not (np.isfinite(frame_period_ns) and np.isfinite(imu_period_ns)):
        return 2
    return int(np.ceil(1.5 * frame_period_ns / imu_period_ns)) + 2


def check_intervals(
    frame_stamps_ns: np.ndarray,
    imu_stamps_ns: np.ndarray,
    time_offset_ns: int = 0,
    max_imu_gap_s: float = 0.05,
    min_imu_samples: int | None = None,
    max_samples: int | None = None,
    max_frame_gap_factor: float = 1.5,
) -> list[IntervalCheck]:
    """Check every frame interval [k, k+1] against the IMU stream (module docstring).

    ``frame_stamps_ns`` (F,) camera clock, sorted; ``imu_stamps_ns`` (M,) sorted. ``max_samples``:
    reject intervals holding more samples (with the two ends) than the padding allows.
    ``max_frame_gap_factor``: reject intervals longer than this many median frame periods
    (dropped camera frames).
    """
    f = np.asarray(frame_stamps_ns, dtype=np.int64) + int(time_offset_ns)
    s = np.asarray(imu_stamps_ns, dtype=np.int64)
    period_f = median_period_ns(f)
    if min_imu_samples is None:
        min_imu_samples = default_min_imu_samples(period_f, median_period_ns(s))
    gaps = np.diff(s) if s.size > 1 else np.zeros(0, dtype=np.int64)
    max_gap_ns = max_imu_gap_s * 1e9
    out: list[IntervalCheck] = []
    for k in range(f.size - 1):
        t0, t1 = int(f[k]), int(f[k + 1])
        lo = int(np.searchsorted(s, t0, side="right")) - 1  # last sample <= t0
        hi = int(np.searchsorted(s, t1, side="left"))  # first sample >= t1
        n_inside = max(0, hi - (lo + 1)) if s.size else 0
        span_gap = float(gaps[max(lo, 0) : hi].max()) * 1e-9 if s.size > 1 and hi > max(lo, 0) else float("nan")
        check = IntervalCheck(k, t0, t1, n_inside, span_gap, "ok")
        if t1 <= t0:
            check.kind, check.detail = "frame stamps not increasing", f"t_k+1 - t_k = {(t1 - t0) * 1e-9:.4f} s"
        elif np.isfinite(period_f) and t1 - t0 > max_frame_gap_factor * period_f:
            check.kind = "camera frame gap"
            check.detail = f"{(t1 - t0) * 1e-9:.3f} s > {max_frame_gap_factor:g} x {period_f * 1e-9:.3f} s frame period"
        elif lo < 0:
            check.kind, check.detail = "no IMU before frame", "the IMU stream starts after t_k"
        elif hi >= s.size:
            check.kind, check.detail = "no IMU after frame", "the IMU stream ends before t_k+1"
        elif span_gap > max_imu_gap_s:
            j = max(lo, 0) + int(np.argmax(gaps[max(lo, 0) : hi] > max_gap_ns))
            check.kind = "IMU gap"
            check.detail = (
                f"{span_gap:.3f} s without IMU from {int(s[j])} ns > max_imu_gap_s={max_imu_gap_s:g} s"
            )
        elif n_inside < min_imu_samples:
            check.kind, check.detail = "too few IMU samples", f"{n_inside} inside < min_imu_samples={min_imu_samples}"
        elif max_samples is not None and n_inside + 2 > max_samples:
            check.kind = "too many IMU samples"
            check.detail = f"{n_inside + 2} with ends > max_imu_samples={max_samples}: raise max_imu_samples"
        out.append(check)
    return out


def count_rejected_intervals(frame_stamps: list[int], imu_stamps: np.ndarray, max_gap_s: float) -> tuple[int, int]:
    """(intervals, rejected) of a converter's frames: an interval is rejected when its IMU coverage
    has a gap > ``max_gap_s`` or the IMU stream does not reach both ends (the kitti2bag/euroc2bag summary)."""
    rejected = 0
    for a, b in itertools.pairwise(frame_stamps):
        lo = np.searchsorted(imu_stamps, a, side="right") - 1
        hi = np.searchsorted(imu_stamps, b, side="left")
        if lo < 0 or hi >= imu_stamps.size:
            rejected += 1
            continue
        gaps = np.diff(imu_stamps[lo : hi + 1]) * 1e-9
        if gaps.size == 0 or gaps.max() > max_gap_s:
            rejected += 1
    return max(len(frame_stamps) - 1, 0), rejected
