"""The estimator's input side: IMU ring buffer, pending frames, time-jump detection, readiness.

Everything here is cheap and thread-safe (one lock, held for microseconds) so the node's IMU
callback never waits behind inference. The processing thread asks :meth:`StreamIntake.readiness`
whether the oldest pending frame can run, and how:

* ``"imu"``: the IMU covers ``t + time_offset_ns`` (or it is a first frame, which needs no IMU);
* ``"absent"``: no IMU, or the newest sample is older than ``t + offset - imu_absent_s``:
  vision-only at once (a stream without IMU is never delayed);
* ``"timeout"``: stream time ``max(now_ns, newest image stamp, newest IMU stamp - offset)`` passed
  ``t + frame_wait_timeout_s``: vision-only with ``flags.imu_timeout``;
* ``None``: keep waiting.

Images of a distorted camera (a :class:`~dynadepth_core.geometry.undistort.CameraCalibration` with
non-zero ``plumb_bob`` / ``rational_polynomial`` / ``equidistant`` D instead of a bare K) are undistorted
here, before they queue, to a pinhole image of the same size whose K is the calibration's ``P[:3, :3]``
(or OpenCV's alpha-0 matrix when P is unset; :mod:`dynadepth_core.geometry.undistort`). The remap
tables are built once per calibration and image size; the frame then carries the pinhole K, so the
depth, its camera_info and the odometry all refer to the pinhole image.

A stamp on either stream older than the newest seen (camera clock) by more than
``backwards_jump_s`` is a time jump (bag loop): buffer and queue are cleared at once, so the new
data is not rejected as out of order, and a reset is requested from the processing thread.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass

import numpy as np

from dynadepth_core.errors import DynaDepthError
from dynadepth_core.estimator.config import EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorInputError
from dynadepth_core.estimator.imu_buffer import ImuBuffer, PushStatus
from dynadepth_core.estimator.types import EstimatorStats
from dynadepth_core.geometry.undistort import CameraCalibration, Undistorter


@dataclass
class Frame:
    """A queued image: stamp (camera clock, ns), (H, W, 3) uint8 RGB, K (3, 3), arrival wall time."""

    stamp_ns: int
    image: np.ndarray
    K: np.ndarray
    t_in: float


class StreamIntake:
    """IMU buffer + bounded frame queue with jump detection; counters go to the shared ``stats``."""

    def __init__(self, config: EstimatorConfig, stats: EstimatorStats, stats_lock: threading.Lock) -> None:
        self.config = config
        self.jump_ns = int(config.backwards_jump_s * 1e9)
        self.buffer = ImuBuffer(config.imu_buffer_len, self.jump_ns)
        self._stats, self._stats_lock = stats, stats_lock
        self._lock = threading.Lock()
        self._pending: collections.deque[Frame] = collections.deque()
        self._last_image_ns: int | None = None
        # Newest stamp per stream (camera clock): jumps are judged within a stream, so an IMU that lags
        # the images by more than the jump threshold is not mistaken for a clock reset.
        self._newest_by_stream: dict[str, int] = {}
        self._reset_request: str | None = None
        self.undistorter = Undistorter()

    # ----------------------------------------------------------------------------------- inputs
    def push_imu(self, stamp_ns: int, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Buffer one sample (never raises for bad samples: they are counted)."""
        self._check_jump(int(stamp_ns) - self.config.time_offset_ns, "IMU")
        status = self.buffer.push(stamp_ns, gyro, accel)
        with self._stats_lock:
            s = self._stats
            s.imu_in += 1
            if status is PushStatus.NONFINITE:
                s.imu_rejected_nonfinite += 1
            elif status is PushStatus.DUPLICATE:
                s.imu_rejected_duplicate += 1
            elif status is PushStatus.OUT_OF_ORDER:
                s.imu_rejected_out_of_order += 1

    def push_image(self, stamp_ns: int, image: np.ndarray, K: np.ndarray | CameraCalibration) -> None:
        """Validate (undistort) and queue a frame; duplicates/out-of-order frames and queue overflow are dropped.

        ``K``: the (3, 3) intrinsics of a pinhole ``image``, or its camera's calibration (scaled to the
        image size and undistorted when its D is non-zero; module docstring).
        """
        if not (isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8):
            got = f"{image.shape} {image.dtype}" if isinstance(image, np.ndarray) else type(image).__name__
            raise EstimatorInputError(f"image must be an (H, W, 3) uint8 RGB array, got {got}; convert it first")
        if isinstance(K, CameraCalibration):
            try:
                image, K = self.undistorter(image, K)
            except DynaDepthError as err:
                raise EstimatorInputError(str(err)) from err
        K_arr = np.asarray(K, dtype=np.float64)
        if K_arr.shape != (3, 3) or not np.isfinite(K_arr).all() or K_arr[0, 0] <= 0 or K_arr[1, 1] <= 0:
            raise EstimatorInputError(
                f"K must be a finite (3, 3) intrinsics matrix with fx, fy > 0, got {K_arr.tolist()}"
            )
        stamp = int(stamp_ns)
        with self._stats_lock:
            self._stats.frames_in += 1
        self._check_jump(stamp, "image")
        with self._lock:
            last = self._last_image_ns
            if last is not None and stamp <= last:  # duplicate or out of order (a jump was handled above)
                self.count_dropped(1)
                return
            self._last_image_ns = stamp
            self._pending.append(Frame(stamp, image, K_arr, time.perf_counter()))
            while len(self._pending) > self.config.max_pending_frames:
                self._pending.popleft()
                self.count_dropped(1)

    def _check_jump(self, t_cam_ns: int, source: str) -> None:
        """Detect a backwards time jump of one stream (camera clock), one reset per jump.

        After a reset the other stream's history is forgotten, so the same bag loop seen on the
        second stream a moment later does not reset the filter again.
        """
        with self._lock:
            newest = self._newest_by_stream.get(source)
            if newest is not None and t_cam_ns < newest - self.jump_ns:
                self._newest_by_stream = {source: t_cam_ns}
                if not self.config.reset_on_backwards_jump:
                    return
                back_s = (newest - t_cam_ns) * 1e-9
                self._reset_request = f"{source} time jumped backwards by {back_s:.3f} s (bag loop or clock reset)"
                self.buffer.clear()
                self.count_dropped(len(self._pending))
                self._pending.clear()
                self._last_image_ns = None
            elif newest is None or t_cam_ns > newest:
                self._newest_by_stream[source] = t_cam_ns

    # ---------------------------------------------------------------------------------- queries
    def count_dropped(self, n: int) -> None:
        """Count ``n`` dropped frames."""
        if n:
            with self._stats_lock:
                self._stats.frames_dropped += n

    @property
    def pending(self) -> int:
        """Frames waiting."""
        with self._lock:
            return len(self._pending)

    def peek(self) -> Frame | None:
        """The oldest pending frame (not removed)."""
        with self._lock:
            return self._pending[0] if self._pending else None

    def pop(self, frame: Frame) -> bool:
        """Remove ``frame`` if it is still the oldest (a reset may have cleared it meanwhile)."""
        with self._lock:
            if self._pending and self._pending[0] is frame:
                self._pending.popleft()
                return True
            return False

    def take_all(self) -> list[Frame]:
        """Remove and return every pending frame, oldest first."""
        with self._lock:
            frames = list(self._pending)
            self._pending.clear()
            return frames

    def take_reset_request(self) -> str | None:
        """The reason of a requested reset (time jump), once."""
        with self._lock:
            reason, self._reset_request = self._reset_request, None
            return reason

    def clear(self) -> None:
        """Forget all IMU samples, pending frames and stream times (a public reset)."""
        self.buffer.clear()
        with self._lock:
            self.count_dropped(len(self._pending))
            self._pending.clear()
            self._last_image_ns = None
            self._newest_by_stream = {}

    def readiness(self, frame: Frame, now_ns: int | None, first_frame: bool) -> str | None:
        """``"imu"`` | ``"absent"`` | ``"timeout"`` | None (keep waiting); see the module docstring."""
        cfg = self.config
        t_imu = frame.stamp_ns + cfg.time_offset_ns
        newest = self.buffer.newest_ns
        if (newest is not None and newest >= t_imu) or first_frame:
            return "imu"
        if newest is None or newest < t_imu - int(cfg.imu_absent_s * 1e9):
            return "absent"
        with self._lock:
            last_image = self._last_image_ns
        candidates = [last_image or frame.stamp_ns, newest - cfg.time_offset_ns]
        if now_ns is not None:
            candidates.append(int(now_ns))
        if max(candidates) - frame.stamp_ns >= int(cfg.frame_wait_timeout_s * 1e9):
            return "timeout"
        return None
