"""The ``depth_node`` executable: online metric depth and camera-IMU fused odometry (issue #8).

A thin rclpy layer over :class:`dynadepth_core.estimator.Estimator`: it declares parameters
(:mod:`dynadepth_ros.params`), converts messages (:mod:`dynadepth_ros.conversions`), delegates
every computation to the estimator, and publishes.

Threads:
  * the executor thread (``main`` spins a SingleThreadedExecutor) runs the short callbacks: the IMU
    callback converts every queued IMU message and hands it to ``Estimator.feed_imu`` (a bounded
    ring buffer behind a lock held for microseconds); image and camera_info callbacks put the image
    into a queue of ``frame_queue`` slots (default 1: only the newest frame waits; an older
    unprocessed one is dropped and counted, so stale frames are never queued) and wake the inference
    thread; the /diagnostics timer.
  * the inference thread (a plain ``threading.Thread``, not an executor callback) submits the newest
    frame, runs every frame that became ready (IMU coverage, or vision-only after the timeout) and
    publishes. It waits on an event (woken by images, IMU that completes a waiting frame and
    parameter changes; otherwise every 0.1 s). Running the networks outside the executor matters:
    rclpy's MultiThreadedExecutor busy-polls while a long callback holds its group, and that Python
    loop took the GIL from the networks (measured: the cpu preset's nets 2.2 s per frame inside the
    executor against 28 ms alone, docs/PERFORMANCE.md).
  ``DepthNode(inference_thread=False)`` leaves the thread out: the caller then calls
  :meth:`DepthNode.work_once` itself (the in-process tests do).

Topics (relative names, remap with ``-r``): subscribes ``image`` (``sensor_msgs/Image``) or
``image/compressed`` (``compressed: true``), ``camera_info``, ``imu``; publishes ``~/depth``
(32FC1 m, NaN invalid, the input image's header), ``~/depth/camera_info``, ``~/depth/colored``
(only computed while subscribed), ``~/points`` (``publish.points``), ``~/odometry`` (``odom`` ->
``base_link``, REP 105), ``~/ego_motion`` and ``/diagnostics``; TF ``odom -> base_link`` where
``tf2_ros`` imports. A bad message never stops the node: it is counted in /diagnostics and logged
once per kind every 10 s.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, PointCloud2
from std_msgs.msg import Header

from dynadepth_core.data.convert import camera_info_calibration
from dynadepth_core.errors import DynaDepthError
from dynadepth_core.estimator.config import RANDOM_CHECKPOINT, EstimatorConfig
from dynadepth_core.estimator.types import EstimatorResult, EstimatorStats
from dynadepth_core.geometry.undistort import CameraCalibration
from dynadepth_ros import conversions as conv
from dynadepth_ros.node_stats import BadInput, NodeStats
from dynadepth_ros.params import PARAMETERS, SPECS, NodeParams, declare_parameters, params_from_values, read_parameters

try:  # tf2 is not available as PyPI wheels (DESIGN.md section 7); with a full ROS install it is.
    from tf2_ros import TransformBroadcaster  # type: ignore[import-not-found, unused-ignore]
except ImportError:  # pragma: no cover - depends on the installation
    TransformBroadcaster = None


def _make_estimator(config: EstimatorConfig) -> Any:
    """Build the estimator (imported lazily: the model import is the slow part of start-up)."""
    from dynadepth_core.estimator import Estimator

    return Estimator(config)


def resolve_threads(threads: int) -> int:
    """The ``threads`` parameter -> torch intra-op threads (0 = auto: the cores this process may use, less one).

    On a 2-core machine one torch thread is faster than two next to the executor, DDS and the camera
    driver (an OpenMP region waits for its slowest thread; docs/PERFORMANCE.md measures both).
    """
    if threads > 0:
        return threads
    from dynadepth_core.estimator.inference import available_cores

    return max(1, available_cores() - 1)


def _as_results(out: Any) -> list[EstimatorResult]:
    """feed_* may return nothing, one result or a list of results (frames waiting for IMU)."""
    if out is None:
        return []
    if isinstance(out, EstimatorResult):
        return [out]
    return list(out)


IMU_DRAIN_MAX = 2000
"""At most this many queued IMU messages are taken in one callback (then the executor gets a turn)."""

_Callback = TypeVar("_Callback", bound=Callable[..., None])


def _guarded(kind: str) -> Callable[[_Callback], _Callback]:
    """Wrap a callback so no exception escapes into the executor (which would stop the node)."""

    def wrap(fn: _Callback) -> _Callback:
        @functools.wraps(fn)
        def guarded(self: DepthNode, *args: Any) -> None:
            try:
                fn(self, *args)
            except Exception as err:  # a bug or a library failure must not kill the node
                self.bad.report(kind, f"{type(err).__name__}: {err}")

        return guarded  # type: ignore[return-value]

    return wrap


def _warm_up(estimator: Any, logger: Any) -> None:
    """One depth + pose pass on a black frame, so the first real frame is not slowed by lazy init.

    Uses the estimator's ModelRunner directly (two preprocess calls keep its buffer parity); the
    filter and the counters are untouched. A failure only costs first-frame latency.
    """
    try:
        runner = estimator.runner
        blank = np.zeros((runner.height, runner.width, 3), np.uint8)
        img_a, img_b = runner.preprocess(blank), runner.preprocess(blank)
        runner.depth(img_b)
        runner.pose(img_a, img_b, with_vg=True)
    except Exception as err:
        logger.info(f"inference warm-up skipped: {type(err).__name__}: {err}")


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
        self._max_imu_gap_ns = int(self.params.estimator.max_imu_gap_s * 1e9)
        self.stats = NodeStats()
        self.bad = BadInput(self._warn)
        self._lock = threading.Lock()  # guards the frame queue, camera_info and pending params
        self._frames: deque[tuple[Image | CompressedImage, float]] = deque()  # bounded by frame_queue
        self._camera_info: CameraCalibration | None = None
        self._frame_headers: dict[int, tuple[Header, float]] = {}
        self._pending_params: NodeParams | None = None
        self._estimator: Any  # set by _build_estimator
        self._estimator_stats: EstimatorStats | None = None
        self._build_estimator(self.params)

        p = self.params
        self._imu_group = MutuallyExclusiveCallbackGroup()
        self._input_group = MutuallyExclusiveCallbackGroup()
        if p.compressed:
            self.create_subscription(
                CompressedImage, "image/compressed", self._on_image, p.qos["image"].profile(),
                callback_group=self._input_group,
            )
        else:
            self.create_subscription(
                Image, "image", self._on_image, p.qos["image"].profile(), callback_group=self._input_group
            )
        self.create_subscription(
            CameraInfo, "camera_info", self._on_camera_info, p.qos["camera_info"].profile(),
            callback_group=self._input_group,
        )
        self._imu_sub: Any = self.create_subscription(
            Imu, "imu", self._on_imu, p.qos["imu"].profile(), callback_group=self._imu_group
        )

        out = p.qos["outputs"].profile()
        self.pub_depth = self.create_publisher(Image, "~/depth", out)
        self.pub_depth_info = self.create_publisher(CameraInfo, "~/depth/camera_info", out)
        self.pub_colored = self.create_publisher(Image, "~/depth/colored", out) if p.publish_colored else None
        self.pub_points = self.create_publisher(PointCloud2, "~/points", out) if p.publish_points else None
        self.pub_odom = self.create_publisher(Odometry, "~/odometry", out)
        self.pub_ego = self.create_publisher(PoseWithCovarianceStamped, "~/ego_motion", out)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._tf: Any = None
        if p.publish_tf:
            if TransformBroadcaster is None:
                self.get_logger().info("tf2_ros is not importable (PyPI wheels): TF odom->base_link is not broadcast; "
                                       "use ~/odometry")
            else:  # pragma: no cover - needs a full ROS install
                self._tf = TransformBroadcaster(self)
        self.create_timer(p.diagnostics_period_s, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if inference_thread:
            self._worker = threading.Thread(target=self._inference_loop, name="depth_node_inference", daemon=True)
            self._worker.start()
        self.get_logger().info(
            f"depth_node started: model={self.model_description} device={self._estimator.device} "
            f"precision={self._estimator.precision} backend={self._estimator.runner.backend} "
            f"threads={self._torch_threads()} input_size={self._estimator.input_size} "
            f"compressed={p.compressed} frames {p.odom_frame}->{p.base_frame}"
        )
        if " failed: " in self._estimator.runner.backend_note:
            self.get_logger().warning(f"backend {self._estimator.runner.backend_note}")

    @staticmethod
    def _torch_threads() -> int:
        import torch

        return int(torch.get_num_threads())

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text)

    # ----------------------------------------------------------------------------- parameters
    def _build_estimator(self, params: NodeParams) -> None:
        config = params.estimator
        if config.checkpoint is None:
            from dynadepth_core.training.checkpoint import default_checkpoint_path

            if not default_checkpoint_path().is_file():
                self.get_logger().error(
                    f"the shipped model {default_checkpoint_path()} is not installed: running an UNTRAINED random "
                    "model (depth is meaningless); set the checkpoint parameter to a trained .pt file"
                )
                config = dataclasses.replace(config, checkpoint=RANDOM_CHECKPOINT)
        torch_threads = resolve_threads(params.threads)
        import torch

        if torch.get_num_threads() != torch_threads:
            torch.set_num_threads(torch_threads)  # process-wide: the node owns its process
        self._estimator = _make_estimator(config)
        _warm_up(self._estimator, self.get_logger())
        self.model_description = str(self._estimator.meta.get("checkpoint", config.checkpoint))
        self._estimator_stats = None

    def _apply_params(self, params: NodeParams) -> None:
        """Rebuild the estimator for new parameters; on failure keep the running one (and say so)."""
        old = self._estimator
        try:
            self._build_estimator(params)
        except DynaDepthError as err:
            self._estimator = old
            self.get_logger().error(f"new parameters not applied, keeping the running estimator: {err}")
            return
        self.params = params
        self._max_imu_gap_ns = int(params.estimator.max_imu_gap_s * 1e9)
        self.get_logger().info(
            f"parameters applied: model={self.model_description} input_size={self._estimator.input_size} "
            f"precision={self._estimator.precision} backend={self._estimator.runner.backend} "
            f"threads={self._torch_threads()}"
        )

    def _on_set_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        """Validate run-time changes; dynamic ones rebuild the estimator before the next frame."""
        values = {spec.name: self.get_parameter(spec.name).value for spec in PARAMETERS}
        for change in changes:
            if change.name in SPECS:
                values[change.name] = change.value
        try:
            new = params_from_values(values)
        except DynaDepthError as err:
            return SetParametersResult(successful=False, reason=str(err))
        ckpt = new.estimator.checkpoint
        if ckpt not in (None, RANDOM_CHECKPOINT) and not Path(ckpt).is_file():
            return SetParametersResult(successful=False, reason=f"checkpoint {ckpt} does not exist")
        if any(c.name in SPECS for c in changes):
            with self._lock:
                self._pending_params = new
            self._wake.set()
        return SetParametersResult(successful=True)

    # ----------------------------------------------------------------------------- callbacks
    @_guarded("internal")
    def _on_imu(self, msg: Imu) -> None:
        estimator = self._estimator
        self._ingest_imu(msg, estimator)
        # One executor dispatch costs far more than a sample (rclpy's wait-set rebuild per callback):
        # take every IMU message already queued right here, so the IMU path keeps up at kHz rates.
        for _ in range(IMU_DRAIN_MAX):
            queued = self._take_queued_imu()
            if queued is None:
                break
            self._ingest_imu(queued, estimator)
        try:
            if estimator.has_ready_frame():
                self._wake.set()  # a frame waiting for IMU coverage can run now
        except DynaDepthError as err:
            self.bad.report("imu", str(err))

    def _take_queued_imu(self) -> Imu | None:
        """The next queued IMU message of the subscription, or None (rclpy's own take call)."""
        sub = self._imu_sub
        if sub is None:
            return None
        try:
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
        except AttributeError as err:  # another rclpy: fall back to one message per callback
            self.get_logger().info(f"IMU batch take unavailable ({err}); one IMU message per callback")
            self._imu_sub = None
            return None
        return None if taken is None else taken[0]

    def _ingest_imu(self, msg: Imu, estimator: Any) -> None:
        try:
            sample = conv.imu_to_arrays(msg)
        except DynaDepthError as err:
            self.bad.report("imu", str(err))
            return
        stats = self.stats
        stats.imu.tick()
        if stats.last_imu_ns is not None and sample[0] - stats.last_imu_ns > self._max_imu_gap_ns:
            stats.imu_gaps_seen += 1
        stats.last_imu_ns = sample[0]
        try:
            estimator.feed_imu(*sample)
        except DynaDepthError as err:
            self.bad.report("imu", str(err))

    @_guarded("internal")
    def _on_image(self, msg: Image | CompressedImage) -> None:
        self.stats.images.tick()
        with self._lock:
            while len(self._frames) >= self.params.frame_queue:
                self._frames.popleft()  # stale: the network is slower than the camera
                self.stats.frames_dropped_stale += 1
            self._frames.append((msg, time.monotonic()))
        self._wake.set()

    @_guarded("internal")
    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            info = camera_info_calibration(msg)  # a distorted camera is undistorted by the estimator
        except DynaDepthError as err:
            self.bad.report("camera_info", str(err))
            return
        with self._lock:
            self._camera_info = info

    @_guarded("internal")
    def _work(self) -> None:
        """One round of inference work: never raises (a failure is counted and logged, the node goes on)."""
        self.work_once()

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

    # ----------------------------------------------------------------------------- processing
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
                return results

    def _call(self, call: Any, kind: str, *args: Any) -> list[EstimatorResult]:
        try:
            return _as_results(call(*args))
        except DynaDepthError as err:
            self.bad.report(kind, str(err))
            return []

    def _submit_frame(
        self, msg: Image | CompressedImage, received: float, info: CameraCalibration | None
    ) -> None:
        try:
            rgb = conv.compressed_to_rgb(msg) if isinstance(msg, CompressedImage) else conv.image_to_rgb(msg)
        except DynaDepthError as err:
            self.bad.report("image", str(err))
            return
        if info is None:
            self.stats.no_camera_info += 1
            self.bad.report("no_camera_info", "image received before any valid camera_info: frame skipped")
            return
        stamp_ns = conv.stamp_to_ns(msg.header.stamp)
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
        p, stats = self.params, self.stats
        flags = result.flags
        if flags.reset and stats.depth.total > 0:  # the node's very first frame is no news
            stats.resets += 1
            stats.last_reset_reason = flags.reset_reason
            self.get_logger().warning(f"filter reset at stamp {result.stamp_ns} ns: {flags.reset_reason or 'reset'}")
        stats.vision_only = bool(flags.vision_only)
        stats.frames_vision_only += int(flags.vision_only)
        depth = result.depth
        self.pub_depth.publish(conv.depth_to_image(depth, header))
        self.pub_depth_info.publish(conv.K_to_camera_info(result.K, depth.shape[1], depth.shape[0], header))
        if self.pub_colored is not None and self.pub_colored.get_subscription_count() > 0:
            self.pub_colored.publish(conv.rgb_to_image(conv.colorize_depth(depth), header))
        if self.pub_points is not None and self.pub_points.get_subscription_count() > 0:
            self.pub_points.publish(conv.depth_to_pointcloud(depth, result.K, header, p.points_stride))
        odom_header = Header(stamp=header.stamp, frame_id=p.odom_frame)
        self.pub_odom.publish(
            conv.odometry_msg(result.T_odom_base, result.cov_pose, result.twist, result.cov_twist, odom_header,
                              p.base_frame)
        )
        if not flags.first_frame:
            self.pub_ego.publish(conv.pose_with_covariance_msg(result.T_ck_ck1, result.cov_ck_ck1, header))
        if self._tf is not None:  # pragma: no cover - needs tf2_ros
            self._broadcast_tf(result, odom_header)
        stats.depth.tick()
        stats.processing_s.append(time.monotonic() - received)
        now_ns = self.get_clock().now().nanoseconds
        stats.latency_s.append(max(now_ns - result.stamp_ns, 0) * 1e-9)

    def _broadcast_tf(self, result: EstimatorResult, header: Header) -> None:  # pragma: no cover
        from geometry_msgs.msg import TransformStamped

        pose = conv.transform_to_pose(result.T_odom_base)
        tf = TransformStamped(header=header, child_frame_id=self.params.base_frame)
        tf.transform.translation.x = pose.position.x
        tf.transform.translation.y = pose.position.y
        tf.transform.translation.z = pose.position.z
        tf.transform.rotation = pose.orientation
        self._tf.sendTransform(tf)

    @_guarded("internal")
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
