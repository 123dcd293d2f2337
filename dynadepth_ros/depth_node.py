"""The ``depth_node`` executable: online metric depth and camera-IMU fused odometry (docs/NODE.md).

A thin rclpy layer over :class:`dynadepth_core.estimator.Estimator`: it declares parameters
(:mod:`.params`), converts messages with the core's one conversion layer (:mod:`dynadepth_core.data.convert`,
duck-typed), leaves every decision to the estimator (checkpoint fallback, threads, warm-up:
:mod:`dynadepth_core.estimator.runtime`; undistortion: its intake) and publishes (:mod:`.outputs`).

Threads: the executor thread (``main`` spins a SingleThreadedExecutor) runs the short callbacks (IMU
taken at most every ``imu_batch_s`` and drained in batches into ``Estimator.feed_imu``; images queued in
``frame_queue`` slots, stale ones dropped and counted; camera_info; /diagnostics). The inference thread
(a plain thread: rclpy's executor busy-polls and took the GIL from the networks, docs/PERFORMANCE.md)
decodes and submits frames, runs those that became ready and publishes; while the newest frame waits for
its IMU coverage it runs that frame's networks ahead (``nets_ahead``, :meth:`Estimator.prepare`);
``inference_thread=False`` leaves it to :meth:`DepthNode.work_once`.
A bad message never stops the node: it is counted in /diagnostics and logged once per kind every 10 s.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistWithCovarianceStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu
from std_msgs.msg import Header

from dynadepth_core.data.convert import (
    camera_info_calibration,
    compressed_to_rgb,
    gnss_velocity_msg_arrays,
    image_msg_to_rgb,
    imu_msg_arrays,
)
from dynadepth_core.errors import DynaDepthError
from dynadepth_core.estimator.runtime import build_runtime_estimator, resolve_threads
from dynadepth_core.estimator.types import EstimatorResult, EstimatorStats
from dynadepth_core.geometry.undistort import CameraCalibration
from dynadepth_ros.conversions import stamp_to_ns
from dynadepth_ros.node_stats import BadInput, NodeStats, guarded, take_queued
from dynadepth_ros.outputs import NodeOutputs
from dynadepth_ros.params import PARAMETERS, SPECS, NodeParams, declare_parameters, read_parameters, validate_changes

__all__ = ["IMU_DRAIN_MAX", "DepthNode", "main", "resolve_threads"]

IMU_DRAIN_MAX = 2000
"""At most this many queued IMU messages are taken in one callback (then the executor gets a turn)."""


class DepthNode(Node):
    """Metric depth and fused odometry node (see the module docstring for topics and threads)."""

    def __init__(
        self, context: Context | None = None, node_name: str = "depth_node", inference_thread: bool = True
    ) -> None:
        super().__init__(node_name, context=context)
        # first: destroy_node (also called by rclpy's context clean-up after a failed start) needs them
        self._wake = threading.Event()  # set: the inference thread has work (or must stop)
        self._stopping = threading.Event()
        self._worker: threading.Thread | None = None
        declare_parameters(self)
        self.params: NodeParams = read_parameters(self)
        self.stats = NodeStats()
        self.bad = BadInput(self.get_logger().warning)
        self._lock = threading.Lock()  # guards the frame queue, camera_info and pending params
        self._frames: deque[tuple[Image | CompressedImage, float]] = deque()  # bounded by frame_queue
        self._camera_info: CameraCalibration | None = None
        self._frame_headers: dict[int, tuple[Header, float]] = {}
        self._pending_params: NodeParams | None = None
        self._estimator_stats: EstimatorStats | None = None
        self._build_estimator(self.params)

        p = self.params
        inputs, imu_group = MutuallyExclusiveCallbackGroup(), MutuallyExclusiveCallbackGroup()
        image_type, image_topic = (CompressedImage, "image/compressed") if p.compressed else (Image, "image")
        self.create_subscription(image_type, image_topic, self._on_image, p.qos["image"].profile(),
                                 callback_group=inputs)
        self.create_subscription(CameraInfo, "camera_info", self._on_camera_info, p.qos["camera_info"].profile(),
                                 callback_group=inputs)
        self._last_imu_take = 0.0  # time.monotonic() of the last IMU callback's end
        self._imu_sub: Any = self.create_subscription(Imu, "imu", self._on_imu_batched, p.qos["imu"].profile(),
                                                      callback_group=imu_group)
        # optional: GNSS velocity (speed updates of the filter, estimator.use_gnss); the node runs without it
        self.create_subscription(TwistWithCovarianceStamped, "gnss/velocity", self._on_gnss, p.qos["gnss"].profile(),
                                 callback_group=inputs)
        self.outputs = NodeOutputs(self, p, p.qos["outputs"].profile())
        self.pub_depth, self.pub_depth_info = self.outputs.depth, self.outputs.depth_info
        self.pub_colored, self.pub_points = self.outputs.colored, self.outputs.points
        self.pub_odom, self.pub_ego = self.outputs.odom, self.outputs.ego
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(p.diagnostics_period_s, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if inference_thread:
            self._worker = threading.Thread(target=self._inference_loop, name="depth_node_inference", daemon=True)
            self._worker.start()
        self.get_logger().info(f"depth_node started: {self._describe()} compressed={p.compressed} "
                               f"frames {p.odom_frame}->{p.base_frame}")
        if " failed: " in str(self._estimator.inference_info["backend_note"]):
            self.get_logger().warning(f"backend {self._estimator.inference_info['backend_note']}")

    def _describe(self) -> str:
        info = self._estimator.inference_info
        return (f"model={self.model_description} device={info['device']} precision={info['precision']} "
                f"backend={info['backend']} threads={self._threads} input_size={self._estimator.input_size}")

    def _build_estimator(self, params: NodeParams) -> None:
        built = build_runtime_estimator(params.estimator, params.threads)
        for error in built.errors:
            self.get_logger().error(error)
        for note in built.notes:
            self.get_logger().info(note)
        self._estimator: Any = built.estimator
        self._threads, self.model_description = built.threads, built.model_description
        self._max_imu_gap_ns = int(params.estimator.max_imu_gap_s * 1e9)
        self._estimator_stats = None

    def _apply_params(self, params: NodeParams) -> None:
        """Rebuild the estimator for new parameters; on failure keep the running one (and say so)."""
        old = (self._estimator, self._threads, self.model_description, self._max_imu_gap_ns)
        try:
            self._build_estimator(params)
        except DynaDepthError as err:
            self._estimator, self._threads, self.model_description, self._max_imu_gap_ns = old
            self.get_logger().error(f"new parameters not applied, keeping the running estimator: {err}")
            return
        self.params = params
        self.get_logger().info(f"parameters applied: {self._describe()}")

    def _on_set_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        """Validate run-time changes; dynamic ones rebuild the estimator before the next frame."""
        current = {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}
        new, reason = validate_changes(current, {c.name: c.value for c in changes})
        if new is None:
            return SetParametersResult(successful=False, reason=reason)
        if any(c.name in SPECS for c in changes):
            with self._lock:
                self._pending_params = new
            self._wake.set()
        return SetParametersResult(successful=True)

    def _on_imu_batched(self, msg: Imu) -> None:
        """The IMU subscription's callback: first wait until ``imu_batch_s`` after the previous one, so
        that one executor wake-up takes every message queued meanwhile (:meth:`_on_imu` drains them).

        An executor round costs ~1 ms of Python (wait-set rebuild, take, dispatch) against ~0.1 ms for
        the sample itself (deserialisation ~30 us, conversion and the estimator's buffer ~15 us); at
        200 Hz one round per message kept the executor thread at 0.22-0.29 of a core, competing with the
        networks on a 2-core machine (docs/PERFORMANCE.md). The wait sleeps
        (GIL released); other callbacks wait for it at most ``imu_batch_s``.
        """
        wait = self.params.imu_batch_s - (time.monotonic() - self._last_imu_take)
        if wait > 0:
            time.sleep(wait)
        self._on_imu(msg)
        self._last_imu_take = time.monotonic()

    @guarded("internal")
    def _on_imu(self, msg: Imu) -> None:
        estimator = self._estimator
        self._ingest_imu(msg, estimator)
        # One executor dispatch costs far more than a sample (rclpy's wait-set rebuild per callback):
        # take every IMU message already queued right here, so the IMU path keeps up at kHz rates.
        for _ in range(IMU_DRAIN_MAX):
            queued, supported = take_queued(self._imu_sub) if self._imu_sub is not None else (None, True)
            if not supported:  # another rclpy: one IMU message per callback
                self.get_logger().info("IMU batch take unavailable: one IMU message per callback")
                self._imu_sub = None
            if queued is None:
                break
            self._ingest_imu(queued, estimator)
        try:
            if estimator.has_ready_frame():
                self._wake.set()  # a frame waiting for IMU coverage can run now
        except DynaDepthError as err:
            self.bad.report("imu", str(err))

    def _ingest_imu(self, msg: Imu, estimator: Any) -> None:
        try:
            sample = imu_msg_arrays(msg, validate=True)
            self.stats.count_imu(sample[0], self._max_imu_gap_ns)
            estimator.feed_imu(*sample)
        except DynaDepthError as err:
            self.bad.report("imu", str(err))

    @guarded("internal")
    def _on_gnss(self, msg: TwistWithCovarianceStamped) -> None:
        try:
            stamp_ns, v_enu, var = gnss_velocity_msg_arrays(msg)
            if not self._estimator.feed_gnss(stamp_ns, v_enu, var):
                self.bad.report("gnss", "GNSS velocity message dropped (non-finite or out of order)")
        except (DynaDepthError, ValueError, AttributeError) as err:
            self.bad.report("gnss", f"bad GNSS velocity message: {err}")

    @guarded("internal")
    def _on_image(self, msg: Image | CompressedImage) -> None:
        self.stats.images.tick()
        with self._lock:
            while len(self._frames) >= self.params.frame_queue:
                self._frames.popleft()  # stale: the network is slower than the camera
                self.stats.frames_dropped_stale += 1
            self._frames.append((msg, time.monotonic()))
        self._wake.set()

    @guarded("internal")
    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            info = camera_info_calibration(msg)  # a distorted camera is undistorted by the estimator
        except DynaDepthError as err:
            self.bad.report("camera_info", str(err))
            return
        with self._lock:
            self._camera_info = info

    def _inference_loop(self) -> None:
        """The inference thread: wait for work (at most 0.1 s: frames waiting for IMU time out), do it."""
        while not self._stopping.is_set():
            self._wake.wait(timeout=0.1)
            self._wake.clear()  # before the work: a wake-up during it triggers another round
            if self._stopping.is_set():
                break
            self._work()

    def destroy_node(self) -> None:
        """Stop the inference thread (it finishes the frame in hand), then destroy the node."""
        self._stopping.set()
        self._wake.set()
        if self._worker is not None and self._worker is not threading.current_thread():
            self._worker.join(timeout=30)
            if self._worker.is_alive():
                self.get_logger().warning("the inference thread did not stop within 30 s")
        super().destroy_node()

    def work_once(self) -> list[EstimatorResult]:
        """Apply pending parameters; submit the waiting frames one by one (oldest first), running and
        publishing every frame that becomes ready; return the results."""
        with self._lock:
            pending, self._pending_params = self._pending_params, None
        if pending is not None:
            self._apply_params(pending)
        results: list[EstimatorResult] = []
        while True:
            with self._lock:
                item = self._frames.popleft() if self._frames else None
                info = self._camera_info
            if item is not None:
                self._submit_frame(item[0], item[1], info)
            ready = self._call(self._estimator.poll, "estimator")
            self._estimator_stats = self._estimator.stats
            for result in ready:
                self._publish(result)
            results += ready
            if item is None:
                if not ready and self.params.nets_ahead:
                    self._prepare()
                return results

    def _prepare(self) -> None:
        """The networks on the frame that waits for its IMU coverage (``nets_ahead``; the IMU callback
        wakes this thread when it is covered and the filter runs then)."""
        try:
            self._estimator.prepare()
        except DynaDepthError as err:
            self.bad.report("estimator", str(err))

    @guarded("internal")
    def _work(self) -> None:  # one round of work_once; a failure is counted and logged, the node goes on
        self.work_once()

    def _call(self, call: Any, kind: str, *args: Any) -> list[EstimatorResult]:
        try:
            return list(call(*args) or [])
        except DynaDepthError as err:
            self.bad.report(kind, str(err))
            return []

    def _submit_frame(self, msg: Image | CompressedImage, received: float, info: CameraCalibration | None) -> None:
        try:
            rgb = compressed_to_rgb(msg) if isinstance(msg, CompressedImage) else image_msg_to_rgb(msg)
        except DynaDepthError as err:
            self.bad.report("image", str(err))
            return
        if info is None:
            self.stats.no_camera_info += 1
            self.bad.report("no_camera_info", "image received before any valid camera_info: frame skipped")
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        self._frame_headers[stamp_ns] = (msg.header, received)
        while len(self._frame_headers) > 64:  # frames the estimator dropped never come back
            self._frame_headers.pop(next(iter(self._frame_headers)))
        # K scaled to the image (and a distorted image undistorted) by the estimator's intake
        self._call(self._estimator.submit_image, "image", stamp_ns, rgb, info)

    def _publish(self, result: EstimatorResult) -> None:
        header_received = self._frame_headers.pop(result.stamp_ns, None)
        if header_received is None:
            return
        header, received = header_received
        self.outputs.publish(result, header, self.params)
        latency_s = (self.get_clock().now().nanoseconds - result.stamp_ns) * 1e-9
        reset = self.stats.count_result(result.flags, time.monotonic() - received, latency_s)
        if reset is not None:
            self.get_logger().warning(f"filter reset at stamp {result.stamp_ns} ns: {reset}")

    @guarded("internal")
    def _publish_diagnostics(self) -> None:
        header = Header(stamp=self.get_clock().now().to_msg())
        msg = self.stats.diagnostics(header, f"{self.get_name()}: depth and odometry", self._estimator_stats,
                                     dict(self.bad.counts))
        self.pub_diag.publish(msg)


def main(args: list[str] | None = None) -> int:
    """Start, spin and shut down the node; 0 on SIGINT."""
    rclpy.init(args=args)
    try:
        node = DepthNode()
    except (DynaDepthError, ParameterException) as err:
        # a bad params file or -p value: one line naming the parameter, no traceback
        print(f"depth_node: error: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()  # the networks run on the node's own inference thread
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
