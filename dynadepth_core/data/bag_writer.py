"""Atomic rosbag2 writer (mcap or sqlite3, bag format version 8) and ROS message builders.

Bags are written with ``rosbags`` (pure Python, no ROS runtime) using a *pinned* typestore per
distro (``Stores.ROS2_HUMBLE`` / ``ROS2_JAZZY`` / ``ROS2_KILTED``), so the embedded message
definitions and type hashes match what that distro's ``ros2 bag`` expects. Version 8 is the newest
metadata format that Humble's rosbag2 reads; Jazzy and Kilted read it as well.

API (used by ``dynadepth synth``, ``kitti2bag``, ``replay`` and the tests)::

    from dynadepth_core.data.bag_writer import (
        BagWriter, image_msg, compressed_image_msg, depth_msg, camera_info_msg, imu_msg,
        odometry_msg, tf_static_msg, IMAGE, COMPRESSED_IMAGE, CAMERA_INFO, IMU, ODOMETRY, TF_MESSAGE)

    with BagWriter(out_dir, storage="mcap", distro="humble", overwrite=False) as bag:
        bag.write("/tf_static", TF_MESSAGE, t0_ns, tf_static_msg([(t0_ns, "base_link", "imu_link", T_base_imu)]))
        bag.write("/camera/camera_info", CAMERA_INFO, t_ns, camera_info_msg(t_ns, "camera_optical_frame", K, W, H))
        bag.write("/camera/image_raw", IMAGE, t_ns, image_msg(t_ns, "camera_optical_frame", rgb_uint8_HW3))
        bag.write("/camera/image_raw/compressed", COMPRESSED_IMAGE, t_ns,
                  compressed_image_msg(t_ns, "camera_optical_frame", rgb, fmt="png"))
        bag.write("/ground_truth/depth", IMAGE, t_ns, depth_msg(t_ns, "camera_optical_frame", depth_f32_HW))
        bag.write("/imu/data", IMU, t_ns, imu_msg(t_ns, "imu_link", gyro3, accel3))
        bag.write("/ground_truth/odom", ODOMETRY, t_ns,
                  odometry_msg(t_ns, "odom", "base_link", p_odom_base, q_odom_base_xyzw, v_lin, v_ang))
    # the bag appears under out_dir only when the `with` block ends without an exception

* ``write(topic, msgtype, stamp_ns, msg)``: the bag (receive) time is ``stamp_ns``; pass the
  message's header stamp so that bag time = header stamp (what ``BagReader`` reports anyway).
  The first write on a topic registers it; ``/tf_static`` (any topic ending in ``tf_static``) is
  offered as reliable + transient-local (latched), everything else reliable + volatile, so
  ``ros2 bag play`` re-publishes the static transforms latched.
* Builders take an optional ``typestore=`` (default: the Humble store). The sensor_msgs /
  nav_msgs / tf2_msgs definitions used here are the same in Humble, Jazzy and Kilted, so a message
  built with one store serialises with any of them.
* Atomicity: the bag is written into a hidden temp directory beside ``out_dir`` and renamed onto it
  by :meth:`BagWriter.close`; on an exception (or :meth:`BagWriter.abort`) the temp directory is
  removed and nothing appears under the final name. An existing ``out_dir`` is refused unless
  ``overwrite=True`` (then it is replaced only after the new bag is complete).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
import torch
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from dynadepth_core.data.errors import BagError
from dynadepth_core.geometry.so3 import matrix_to_quat

Storage = Literal["mcap", "sqlite3"]
Distro = Literal["humble", "jazzy", "kilted"]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TWIST_COV = "geometry_msgs/msg/TwistWithCovarianceStamped"

_STORES: dict[str, Stores] = {
    "humble": Stores.ROS2_HUMBLE,
    "jazzy": Stores.ROS2_JAZZY,
    "kilted": Stores.ROS2_KILTED,
}
_STORAGES: dict[str, StoragePlugin] = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_TYPESTORES: dict[str, Typestore] = {}

# rmw's "infinite" duration, as real `ros2 bag record` metadata shows it for default QoS.
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


def typestore_for(distro: str) -> Typestore:
    """The pinned rosbags typestore of a ROS 2 distro (``humble``, ``jazzy``, ``kilted``), cached."""
    if distro not in _STORES:
        raise BagError(f"unknown ROS 2 distro {distro!r}: use one of {sorted(_STORES)}")
    if distro not in _TYPESTORES:
        _TYPESTORES[distro] = get_typestore(_STORES[distro])
    return _TYPESTORES[distro]


def _qos(durability: QosDurability, depth: int) -> Qos:
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE,
        durability=durability,
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )


LATCHED_QOS = _qos(QosDurability.TRANSIENT_LOCAL, 1)
DEFAULT_QOS = _qos(QosDurability.VOLATILE, 10)


class BagWriter:
    """Write one rosbag2 bag atomically (see the module docstring).

    Args:
        out_dir: the bag directory to create (``metadata.yaml`` + one ``.mcap``/``.db3`` file).
        storage: ``"mcap"`` (default) or ``"sqlite3"``.
        distro: typestore whose message definitions are embedded: ``humble``, ``jazzy``, ``kilted``.
        overwrite: replace an existing ``out_dir`` (only once the new bag is complete).
    """

    def __init__(
        self, out_dir: str | os.PathLike[str], storage: str = "mcap", distro: str = "humble", overwrite: bool = False
    ) -> None:
        if storage not in _STORAGES:
            raise BagError(f"unknown bag storage {storage!r}: use 'mcap' or 'sqlite3'")
        self.out_dir = Path(out_dir)
        self.storage = storage
        self.distro = distro
        self.typestore = typestore_for(distro)
        self.overwrite = overwrite
        if self.out_dir.exists() and not overwrite:
            raise BagError(f"bag output {self.out_dir} exists already: choose another path or pass overwrite=True")
        self._tmp_root: Path | None = None
        self._writer: Writer | None = None
        self._connections: dict[str, Any] = {}
        self._msgtypes: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> BagWriter:
        """Create the temp directory and open the storage (done by ``with`` or the first write)."""
        if self._writer is not None:
            return self
        if self._closed:
            raise BagError(f"bag writer for {self.out_dir} is closed already: create a new BagWriter")
        parent = self.out_dir.parent
        parent.mkdir(parents=True, exist_ok=True)
        self._tmp_root = Path(tempfile.mkdtemp(prefix=f".{self.out_dir.name}.partial-", dir=parent))
        # The bag itself lives in a subdirectory with the final name, so its storage file is
        # called <name>.mcap / <name>.db3 exactly as if written in place.
        writer = Writer(self._tmp_root / self.out_dir.name, version=8, storage_plugin=_STORAGES[self.storage])
        try:
            writer.open()
        except (WriterError, OSError) as err:
            self._remove_tmp()
            raise BagError(f"cannot open bag {self.out_dir} for writing: {err}") from err
        self._writer = writer
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def abort(self) -> None:
        """Discard everything written so far; nothing appears under ``out_dir``."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.abort()
            except Exception:  # the temp dir is removed below anyway
                pass
        self._remove_tmp()
        self._closed = True

    def close(self) -> Path:
        """Finish the bag (index + metadata.yaml) and rename it onto ``out_dir``. Returns ``out_dir``."""
        if self._closed and self._writer is None:
            return self.out_dir
        self.open()
        assert self._writer is not None and self._tmp_root is not None
        writer, self._writer = self._writer, None
        try:
            writer.close()
            built = self._tmp_root / self.out_dir.name
            if self.out_dir.exists():
                if not self.overwrite:
                    raise BagError(f"bag output {self.out_dir} appeared while writing: not overwriting it")
                old = self._tmp_root / ".replaced"
                os.replace(self.out_dir, old)
            os.replace(built, self.out_dir)
        except BaseException:
            self._remove_tmp()
            self._closed = True
            raise
        self._remove_tmp()
        self._closed = True
        return self.out_dir

    def _remove_tmp(self) -> None:
        if self._tmp_root is not None:
            shutil.rmtree(self._tmp_root, ignore_errors=True)
            self._tmp_root = None

    # ------------------------------------------------------------------ writing
    def write(self, topic: str, msgtype: str, stamp_ns: int, msg: object) -> None:
        """Serialise ``msg`` (a rosbags message of ``msgtype``) on ``topic`` at bag time ``stamp_ns``."""
        self.open()
        assert self._writer is not None
        have = getattr(msg, "__msgtype__", None)
        if have != msgtype:
            raise BagError(f"message for {topic} is a {have!r}, not {msgtype!r}: build it with the matching helper")
        if topic in self._msgtypes and self._msgtypes[topic] != msgtype:
            raise BagError(f"topic {topic} was registered as {self._msgtypes[topic]}, cannot also write {msgtype}")
        stamp_ns = int(stamp_ns)
        if stamp_ns < 0:
            raise BagError(f"negative bag time {stamp_ns} ns on {topic}: stamps are ns since the epoch")
        conn = self._connections.get(topic)
        if conn is None:
            qos = LATCHED_QOS if topic.endswith("tf_static") else DEFAULT_QOS
            try:
                conn = self._writer.add_connection(
                    topic, msgtype, typestore=self.typestore, offered_qos_profiles=[qos]
                )
            except Exception as err:
                raise BagError(f"cannot add topic {topic} ({msgtype}) to {self.out_dir}: {err}") from err
            self._connections[topic] = conn
            self._msgtypes[topic] = msgtype
            self.counts[topic] = 0
        try:
            data = self.typestore.serialize_cdr(msg, msgtype)
        except Exception as err:
            raise BagError(f"cannot serialise {msgtype} for {topic}: {err}") from err
        self._writer.write(conn, stamp_ns, data)
        self.counts[topic] += 1


# ---------------------------------------------------------------------- message builders
def _ts(typestore: Typestore | None) -> Typestore:
    return typestore if typestore is not None else typestore_for("humble")


def _header(ts: Typestore, stamp_ns: int, frame_id: str) -> Any:
    stamp_ns = int(stamp_ns)
    time = ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return ts.types["std_msgs/msg/Header"](stamp=time, frame_id=frame_id)


def _vec3(ts: Typestore, v: Sequence[float] | np.ndarray) -> Any:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    return ts.types["geometry_msgs/msg/Vector3"](x=float(a[0]), y=float(a[1]), z=float(a[2]))


def _quat(ts: Typestore, q_xyzw: Sequence[float] | np.ndarray) -> Any:
    q = np.asarray(q_xyzw, dtype=np.float64).reshape(4)
    return ts.types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def _cov(c: Sequence[float] | np.ndarray | None, n: int, name: str) -> np.ndarray:
    """A row-major n x n covariance: None -> zeros ("unknown" per REP 145), (n,) -> diagonal."""
    if c is None:
        return np.zeros(n * n, dtype=np.float64)
    a = np.asarray(c, dtype=np.float64)
    if a.shape == (n,):
        a = np.diag(a)
    if a.size != n * n:
        raise BagError(f"{name} must have {n}x{n} (or {n} diagonal) entries, got shape {a.shape}")
    return a.reshape(n * n).copy()


def image_msg(stamp_ns: int, frame_id: str, rgb: np.ndarray, typestore: Typestore | None = None) -> Any:
    """sensor_msgs/Image ``rgb8`` from ``rgb (H, W, 3) uint8``."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise BagError(f"image_msg needs an (H, W, 3) uint8 RGB array, got {rgb.dtype} {rgb.shape}")
    ts = _ts(typestore)
    h, w = rgb.shape[:2]
    return ts.types[IMAGE](
        header=_header(ts, stamp_ns, frame_id), height=h, width=w, encoding="rgb8", is_bigendian=0,
        step=w * 3, data=np.ascontiguousarray(rgb).reshape(-1),
    )


def compressed_image_msg(
    stamp_ns: int, frame_id: str, rgb: np.ndarray, fmt: str = "png", typestore: Typestore | None = None,
    jpeg_quality: int = 95,
) -> Any:
    """sensor_msgs/CompressedImage (``png`` lossless or ``jpeg``) from ``rgb (H, W, 3) uint8``.

    The ``format`` field follows image_transport: ``"rgb8; png compressed bgr8"`` style strings, so
    both ROS tools and :func:`dynadepth_core.data.convert.compressed_to_rgb` decode it.
    """
    import cv2

    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise BagError(f"compressed_image_msg needs an (H, W, 3) uint8 RGB array, got {rgb.dtype} {rgb.shape}")
    if fmt not in ("png", "jpeg"):
        raise BagError(f"compressed image format {fmt!r} unsupported: use 'png' or 'jpeg'")
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == "jpeg" else []
    ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", bgr, params)
    if not ok:
        raise BagError(f"OpenCV could not encode a {rgb.shape} image as {fmt}")
    ts = _ts(typestore)
    return ts.types[COMPRESSED_IMAGE](
        header=_header(ts, stamp_ns, frame_id), format=f"rgb8; {fmt} compressed bgr8",
        data=np.asarray(buf, dtype=np.uint8).reshape(-1),
    )


def depth_msg(stamp_ns: int, frame_id: str, depth: np.ndarray, typestore: Typestore | None = None) -> Any:
    """sensor_msgs/Image ``32FC1`` (metres, NaN where invalid, REP 118) from ``depth (H, W)``."""
    if depth.ndim != 2:
        raise BagError(f"depth_msg needs an (H, W) array, got shape {depth.shape}")
    d = np.ascontiguousarray(depth, dtype="<f4")
    ts = _ts(typestore)
    h, w = d.shape
    return ts.types[IMAGE](
        header=_header(ts, stamp_ns, frame_id), height=h, width=w, encoding="32FC1", is_bigendian=0,
        step=w * 4, data=d.view(np.uint8).reshape(-1),
    )


def camera_info_msg(
    stamp_ns: int, frame_id: str, K: np.ndarray, width: int, height: int,
    D: Sequence[float] | np.ndarray | None = None, typestore: Typestore | None = None,
) -> Any:
    """sensor_msgs/CameraInfo ``plumb_bob`` with ``K (3, 3)``, ``D`` (5, zeros), R = I, P = [K | 0]."""
    k = np.asarray(K, dtype=np.float64)
    if k.shape != (3, 3):
        raise BagError(f"camera_info_msg needs K of shape (3, 3), got {k.shape}")
    d = np.zeros(5) if D is None else np.asarray(D, dtype=np.float64).reshape(-1)
    ts = _ts(typestore)
    p = np.concatenate([k, np.zeros((3, 1))], axis=1)
    roi = ts.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return ts.types[CAMERA_INFO](
        header=_header(ts, stamp_ns, frame_id), height=int(height), width=int(width), distortion_model="plumb_bob",
        d=d, k=k.reshape(9).copy(), r=np.eye(3).reshape(9), p=p.reshape(12), binning_x=0, binning_y=0, roi=roi,
    )


def imu_msg(
    stamp_ns: int, frame_id: str, gyro: Sequence[float] | np.ndarray, accel: Sequence[float] | np.ndarray,
    orientation_xyzw: Sequence[float] | np.ndarray | None = None,
    gyro_cov: Sequence[float] | np.ndarray | None = None,
    accel_cov: Sequence[float] | np.ndarray | None = None,
    orientation_cov: Sequence[float] | np.ndarray | None = None,
    typestore: Typestore | None = None,
) -> Any:
    """sensor_msgs/Imu: ``gyro`` rad/s and ``accel`` m/s^2 specific force in ``frame_id`` (3,) each.

    Covariances are (3, 3) or a (3,) diagonal; None means unknown (all zeros, REP 145). Without an
    orientation estimate the orientation is the identity and ``orientation_covariance[0] = -1``
    (REP 145: "no orientation").
    """
    ts = _ts(typestore)
    if orientation_xyzw is None:
        q = _quat(ts, (0.0, 0.0, 0.0, 1.0))
        ocov = np.zeros(9)
        ocov[0] = -1.0
    else:
        q = _quat(ts, orientation_xyzw)
        ocov = _cov(orientation_cov, 3, "orientation_cov")
    return ts.types[IMU](
        header=_header(ts, stamp_ns, frame_id), orientation=q, orientation_covariance=ocov,
        angular_velocity=_vec3(ts, gyro), angular_velocity_covariance=_cov(gyro_cov, 3, "gyro_cov"),
        linear_acceleration=_vec3(ts, accel), linear_acceleration_covariance=_cov(accel_cov, 3, "accel_cov"),
    )


def odometry_msg(
    stamp_ns: int, frame_id: str, child_frame_id: str, p: Sequence[float] | np.ndarray,
    q_xyzw: Sequence[float] | np.ndarray, v_lin: Sequence[float] | np.ndarray, v_ang: Sequence[float] | np.ndarray,
    pose_cov: Sequence[float] | np.ndarray | None = None, twist_cov: Sequence[float] | np.ndarray | None = None,
    typestore: Typestore | None = None,
) -> Any:
    """nav_msgs/Odometry: pose of ``child_frame_id`` in ``frame_id`` (``p`` m, ``q_xyzw``) and its twist.

    Per the message definition the twist (``v_lin`` m/s, ``v_ang`` rad/s) is expressed in
    ``child_frame_id`` axes. Covariances are 6x6 (or 6 diagonal) in ROS order [x, y, z, roll, pitch, yaw].
    """
    ts = _ts(typestore)
    a = np.asarray(p, dtype=np.float64).reshape(3)
    point = ts.types["geometry_msgs/msg/Point"](x=float(a[0]), y=float(a[1]), z=float(a[2]))
    pose = ts.types["geometry_msgs/msg/Pose"](position=point, orientation=_quat(ts, q_xyzw))
    twist = ts.types["geometry_msgs/msg/Twist"](linear=_vec3(ts, v_lin), angular=_vec3(ts, v_ang))
    return ts.types[ODOMETRY](
        header=_header(ts, stamp_ns, frame_id), child_frame_id=child_frame_id,
        pose=ts.types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=_cov(pose_cov, 6, "pose_cov")),
        twist=ts.types["geometry_msgs/msg/TwistWithCovariance"](
            twist=twist, covariance=_cov(twist_cov, 6, "twist_cov")
        ),
    )


def gnss_velocity_msg(
    stamp_ns: int, frame_id: str, v_enu: Sequence[float] | np.ndarray, cov_diag: Sequence[float] | np.ndarray,
    typestore: Typestore | None = None,
) -> Any:
    """geometry_msgs/TwistWithCovarianceStamped of a GNSS velocity (``/gnss/velocity``, bags/README.md).

    ``v_enu`` (3,) [m/s]: the receiver's velocity in a local East-North-Up frame ``frame_id``
    (``enu``); ``cov_diag`` (3,) [(m/s)^2]: its per-axis variance. The angular part is unknown: zero
    twist with variance -1 on its diagonal (the "not measured" convention of REP 145/sensor_msgs).
    """
    ts = _ts(typestore)
    c = np.asarray(cov_diag, dtype=np.float64).reshape(-1)
    if c.shape != (3,) or not np.all(np.isfinite(c)) or np.any(c <= 0):
        raise BagError(f"cov_diag must be 3 positive finite variances [(m/s)^2], got {c.tolist()}")
    cov = np.diag(np.concatenate([c, [-1.0, -1.0, -1.0]])).reshape(36)
    twist = ts.types["geometry_msgs/msg/Twist"](linear=_vec3(ts, v_enu), angular=_vec3(ts, np.zeros(3)))
    return ts.types[TWIST_COV](
        header=_header(ts, stamp_ns, frame_id),
        twist=ts.types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov),
    )


def tf_static_msg(
    transforms: Sequence[tuple[int, str, str, np.ndarray]], typestore: Typestore | None = None
) -> Any:
    """tf2_msgs/TFMessage from ``[(stamp_ns, parent, child, T_parent_child (4, 4)), ...]``.

    ``T_parent_child`` maps child-frame points into the parent frame (tf's parent->child transform).
    """
    ts = _ts(typestore)
    out = []
    for stamp_ns, parent, child, t_pc in transforms:
        m = np.asarray(t_pc, dtype=np.float64)
        if m.shape != (4, 4):
            raise BagError(f"transform {parent}->{child} must be 4x4, got {m.shape}")
        q = matrix_to_quat(torch.from_numpy(m[:3, :3].copy())).numpy()
        tr = ts.types["geometry_msgs/msg/Transform"](translation=_vec3(ts, m[:3, 3]), rotation=_quat(ts, q))
        out.append(
            ts.types["geometry_msgs/msg/TransformStamped"](
                header=_header(ts, stamp_ns, parent), child_frame_id=child, transform=tr
            )
        )
    return ts.types[TF_MESSAGE](transforms=out)
