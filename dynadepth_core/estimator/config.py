"""Configuration of the estimator facade: one typed dataclass, validated, loadable from a dict.

The ROS node maps its parameters 1:1 onto these fields (``EstimatorConfig.from_dict``), and
``dynadepth replay`` fills them from its options, so both run the very same estimator.

Clocks: image stamps are on the camera clock, IMU stamps on the IMU clock, with
``t_imu = t_cam + time_offset_ns``. All durations are in seconds (float) except that offset (int ns).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from dynadepth_core.estimator.errors import EstimatorConfigError
from dynadepth_core.geometry.tracks import TRANSLATION_SOURCES
from dynadepth_core.imu.types import ImuNoise

Device = Literal["auto", "cpu", "cuda"]
Precision = Literal["auto", "fp32", "bf16", "fp16"]
Backend = Literal["eager", "compile"]
VgInit = Literal["nets", "static"]

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("auto", "fp32", "bf16", "fp16")
BACKENDS = ("auto", "eager", "compile", "jit", "onnxruntime")
PARALLEL_NETS = ("auto", "parallel", "serial")  # not on/off: YAML and ROS -p would read those as booleans
VG_INITS = ("alignment", "nets", "static")
EKF_BACKENDS = ("numpy", "torch")
VISUAL_TRANSLATIONS = TRANSLATION_SOURCES
ONLINE_SCALES = ("auto", "off", "imu", "gnss")
RANDOM_CHECKPOINT = "random"
# the tracks' relative 1-sigmas along / sideways / up-down across the step (EstimatorConfig.tracks_rel_sigma):
# white-noise equivalents rms * sqrt((1 + rho) / (1 - rho)) of the validation drives' tracks (seeds 50-53,
# twelfth session: RMS 3.0 / 1.15 / 0.42 %, rho 0.55 / 0.73 / 0.48). Re-measured in the twenty-sixth session
# (`python -m benchmarks.tracks_noise`, pooled white equivalents): the default world's 640x192 validation drives
# 4.0 / 1.3 / 0.8 %, its test drives 6.8 / 1.0 / 0.7 %, the held-out street world 22 / 3.6 / 1.5 %. Kept: a default
# has to hold on worlds not seen, and the filter matches the covariance to each drive's innovations
# (innovation_noise) anyway; a rig measures its own with that benchmark
TRACKS_REL_SIGMA = (0.056, 0.029, 0.007)
# EstimatorConfig overrides for wheeled vehicles (mirrored by config/estimator/wheeled_vehicle.yaml, which
# says why; a test keeps the two equal): the no-side-slip constraint, 0.1 m/s chosen on validation seed 50, and
# the unobserved yaw of the direction of travel it considers, 0.0087 rad (0.5 deg: a real car's, KITTI's OXTS);
# and, since the eighteenth session, the camera + IMU filter's smaller unmodelled acceleration (0.2, a car's
# motion is smooth and the constraint holds two of its axes) and its chi^2 gate on the visual update (22.46,
# 6 dof 99.9 %): both chosen on the 640x192 validation drives (docs/RESULTS.md, eighteenth session); since the
# nineteenth, the start-up frames smoothed through the IMU from the sixth interval on (same drives); since the
# twenty-fifth, that yaw learned online from the tracks (0.0087 its prior, 0.002 rad/sqrt(s) its walk: a real
# car's slip varies by ~0.28 deg RMS over seconds; estimator.mount_yaw, docs/EKF.md); since the twenty-ninth, the
# constraint's vertical 1-sigma 0.08 m/s, 0.04 with GNSS (where the same validation drives' vertical (e/sigma)^2 is 1).
WHEELED_VEHICLE: dict[str, float | bool] = {
    "nonholonomic_std": 0.1, "nonholonomic_yaw_std": 0.0087, "nonholonomic_yaw_estimate": True,
    "nonholonomic_yaw_walk": 0.002, "unmodelled_accel": 0.2, "nis_gate": 22.46, "align_smooth_min_intervals": 6,
    "nonholonomic_vertical_std": 0.08, "gnss_nonholonomic_vertical_std": 0.04}
"""``checkpoint`` value that builds a randomly initialised model (tests, benchmarks; no weights)."""


def _eye4() -> np.ndarray:
    return np.eye(4, dtype=np.float64)


@dataclass
class EstimatorConfig:
    """Everything the estimator needs besides the sensor streams.

    Model and inference
        checkpoint: path of a ``.pt`` checkpoint; ``None`` = the shipped model
            (``training.checkpoint.default_checkpoint_path()``); ``"random"`` = a randomly
            initialised model of ``random_preset`` (for tests/benchmarks; seeded by ``seed``).
        device: ``auto`` (cuda if available, else cpu), ``cpu``, ``cuda``.
        precision: ``auto`` (bf16 on CPUs with AMX/avx512_bf16, fp16 on CUDA, else fp32),
            ``fp32``, ``bf16``, ``fp16`` (fp16 only on CUDA).
        backend: ``auto`` (default: on the CPU ``jit`` for bf16 and ``onnxruntime`` for fp32, the
            fastest paths measured in the node; ``eager`` on CUDA; eager if building the graph fails),
            ``eager``, ``compile`` (``torch.compile``; needs a C++ compiler on CPU), ``jit``
            (TorchScript trace + freeze; with bf16 the weights are converted once, heads fp32) or
            ``onnxruntime`` (ONNX Runtime CPU, float32; needs ``onnxruntime``). See fast_backends.
        parallel_nets: ``parallel``: the pose net runs in a second thread while the depth net runs
            (CPU; two nets at once instead of one net on two cores: no OpenMP barrier per op, so
            it degrades gracefully on a shared machine); ``auto`` (default) = parallel when the
            device is the CPU and at least twice torch's intra-op threads cores are available;
            ``serial``: one after the other.
        channels_last: ``None`` = on for bf16/fp16, off for fp32; or force it.
        input_size: network input ``(H, W)`` in pixels; ``None`` = the checkpoint's.
        depth_at_input_resolution: output depth at the input image's resolution (pixel-aligned
            with it; default) or at the network's.
        max_output_depth_m: depths beyond this are NaN in the output (``None`` = keep all).

    Sensors
        T_cb: camera-from-IMU extrinsics ``T_cam_imu`` (4, 4), ``x_c = T_cb x_b``.
        T_base_imu: pose of the IMU in ``base_link`` (4, 4); identity (default) makes the IMU frame
            ``b`` the ``base_link`` of the published odometry (REP 105 child frame).
        time_offset_ns: camera-IMU clock offset, ``t_imu = t_cam + time_offset_ns``.
        imu_noise: continuous-time noise densities (:class:`~dynadepth_core.imu.types.ImuNoise`).

    Buffering and robustness
        imu_buffer_len: IMU ring-buffer capacity in samples (oldest dropped first; never blocks).
        max_pending_frames: frames waiting for IMU coverage; beyond it the oldest is dropped.
        frame_wait_timeout_s: a frame waits at most this long (stream time) for IMU coverage of
            ``t + offset``, then runs vision-only with ``flags.imu_timeout``.
        imu_absent_s: if the newest IMU sample is older than ``t + offset - imu_absent_s`` (or
            there was none), the frame runs vision-only at once instead of waiting.
        max_imu_gap_s: IMU samples further apart than this inside a frame interval make it
            untrusted: that pair runs vision-only with ``flags.imu_gap``.
        reset_on_backwards_jump: reset filter and buffers when time jumps backwards (bag loop).
        backwards_jump_s: a stamp older than the newest by more than this is a time jump; a
            smaller step backwards is an out-of-order sample and is rejected (counted).
        long_gap_s: frames further apart than this reset the filter (``flags.reset``), unless the IMU
            covers the whole gap without gaps (frames dropped while inference was slow): then the IMU
            prior bridges it and that one pose-net measurement is ignored.

    Filter initialisation (recursive EKF, see docs/ESTIMATOR.md)
        vg_init: ``alignment`` (default) = visual-inertial alignment of the first ``align_window_s``
            of IMU-covered frames (:mod:`.vi_init`; the pose net alone is published until then);
            ``nets`` = v and g from the velocity/gravity nets on the first pair (only for models whose
            M_v/M_g were trained from sensors, e.g. GNSS speed); ``static`` = the rig starts at rest
            (v = 0, g from the mean accelerometer reading).
        align_window_s, align_max_window_s: the alignment starts once its intervals span
            ``align_window_s`` [s]; while it is ill-conditioned the window grows to
            ``align_max_window_s`` and then slides.
        align_fix_scale: scale of the pose net's translations in the alignment (1.0: the shipped
            nets are metric); ``None`` estimates it (needs excitation: handheld/drone motion).
        align_min_condition: conditioning the alignment needs (``imu.alignment``; 1/condition is the
            worst 1-sigma of gravity direction [rad] / relative scale).
        align_smooth_min_intervals: while the window fills, the published translation of the newest interval
            is taken from a solve of the intervals so far (past frames only: the visual translations
            smoothed through the IMU, ``vi_init.AlignmentWindow``) once it holds this many; its covariance
            stays the visual one (an upper bound). The start itself is unchanged. 0 (default) = off (the
            visual translation). The wheeled-vehicle profile uses 6: camera + IMU RPE on the 640x192
            validation drives 1.83 -> 1.79 % clean, 3.18 -> 2.83 % under moving objects, 2.30 -> 2.28 % with
            illumination changes (docs/EKF.md, nineteenth session); on two drone validation drives mixed.
        nis_gate: chi^2 threshold (6 dof) on a pose-net update's NIS; a larger NIS keeps the IMU
            prior for that frame (``gain_norm`` 0, ``flags.gated``); 22.46 = the 99.9 % quantile.
            Default ``None`` (never gate): measured on the synthetic drives it never fired on clean
            images and made degraded ones worse (docs/EKF.md).
        pose_scale_std: relative 1-sigma of the pose net's translation scale error, a *consider*
            term: the filter and the alignment use ``Gamma_t + pose_scale_std^2 p p^T`` for the
            translation block (the error is a slowly varying scale, not white). 0 = off; 0.03 was
            chosen on the validation drive (seed 50): fused NEES 6.3 -> 5.5, RPE unchanged (docs/EKF.md).
        pose_var_scale: six factors on the diagonal of the pose net's covariance as the filter uses it,
            ``[rx, ry, rz, tx, ty, tz]`` in camera axes (``Gamma <- D Gamma D``, ``D = diag(sqrt(f))``):
            a per-axis correction on top of the model's own calibration. Default ones: the calibration
            is the model's (``pose_cov_scale`` in its card, fitted on its validation bags from sensors
            only, ``training.calibration``) and the filter adapts it online (``pose_noise_adapt``).
            Until 2026-12-18 the default was ``[1, 1, 1, 0.0016, 1, 1]``, fitted to one model by hand
            (RESULTS.md).
        pose_noise_adapt: match the pose net's measurement covariance per axis to the residuals of
            the net against the filter's IMU prediction, online (``estimator.innovation_noise``): an
            upper bound on the net's error per axis, so a net that errs more than its calibration on
            this rig is trusted less, and one that errs less is trusted more. Measured on the
            synthetic drives: fused NEES on a held-out street family 37 -> 4.6, default world
            unchanged within 0.1 % RPE (wheeled-vehicle profile; RESULTS.md, 2026-12-18 fifth session).
        pose_noise_window: the running mean's length [frames] (exponential weight 1/window).
        pose_noise_warmup: residuals needed before the factors leave 1.
        pose_noise_settle: residuals not used after each filter (re)start: the first update's
            innovation holds the start's velocity error, not the net's (178 mm sideways on one test
            drive against ~3 mm later; docs/EKF.md).
        ekf_backend: ``numpy`` (default) or ``torch``: the back end of the one EKF implementation
            (``ekf.run_filter_numpy`` / ``ekf.run_filter``; same numbers, torch ~10x slower per frame).
        p0_vel_var, p0_grav_var: initial variances of v [m^2/s^2] and g [m^2/s^4] per axis for the
            ``nets``/``static`` initialisations and after vision-only frames (``alignment`` uses the
            solve's covariance).
        unmodelled_accel: [m/s^2/sqrt(Hz)] added in quadrature to ``imu_noise.accel_noise`` in the
            runtime filter's process noise. It stands for what a white-noise IMU model leaves out: the
            pose net's and the velocity head's errors are correlated over many frames, and without
            this term the filter shrinks the velocity variance far below the real error (fused NEES
            34-184 instead of 6). 1.0 was chosen on the validation drive (seed 50); on the unseen
            test drives it brought NEES to 9-15 and the fused RPE from 0.110 to 0.093 m mean
            (docs/EKF.md). 0 = the sensor noise alone.
        p0_bias_gyro_var, p0_bias_accel_var: initial bias variances per axis.

    GNSS velocity (optional sensor, ``Estimator.feed_gnss``; docs/ESTIMATOR.md)
        use_gnss: apply a speed update ``|v|`` from each GNSS velocity message (frame-free: no heading
            needed) to the interval it falls in. Without messages nothing changes.
        baselines: also run the evaluation baselines beside the published filter: the filter without
            GNSS (``EstimatorResult.T_ck_ck1_vio``), IMU-only dead reckoning
            (``T_ck_ck1_dead_reckoning``) and GNSS dead reckoning (``T_ck_ck1_gnss``). Off by default
            (the node publishes none of them, and each costs about one filter step per frame);
            ``dynadepth eval`` and ``benchmarks.eval_odometry`` turn it on.
        gnss_vertical: also update with the GNSS's vertical (up) speed along the filter's gravity
            (frame-free as well: the level frame's up is gravity; no heading needed).
        gnss_time_offset_ns: GNSS-receiver clock offset, ``t_gnss = t_cam + gnss_time_offset_ns``.
        gnss_min_speed_m_s: below this speed no update (|v| is biased and its direction undefined near 0).
        gnss_gate: chi^2 (1 dof) gate on the speed update's NIS; 10.83 = 99.9 %; ``None`` never gates.
        gnss_var_floor: [(m/s)^2] lower bound of the speed variance taken from the message covariance
            (also used when the message says "unknown").
        gnss_unmodelled_accel: [m/s^2/sqrt(Hz)] the filter's ``unmodelled_accel`` while GNSS speed
            arrives (the speed pins the velocity, so less process noise is needed); ``None`` = the same.
        gnss_pose_scale_std: ``pose_scale_std`` of the GNSS-aided filter (``None`` = the same).
        gnss_nis_gate: ``nis_gate`` of the GNSS-aided filter (``None`` = the same as ``nis_gate``): with
            the speed pinning the velocity, its prior can reject a failing pose net.
        gnss_refine_alignment: re-solve the alignment's start (gravity, velocity) with the GNSS speeds
            of its window for the GNSS-aided filter (``vi_init.refine_with_speeds``).
        nonholonomic_std: [m/s] wheeled-vehicle pseudo-measurement "no side slip, no vertical speed"
            of base_link (``T_base_imu``) on the filter, with GNSS and without (the camera + IMU filter,
            also the one beside the GNSS-aided filter, since 2026-12-24: camera + IMU RPE on the 640x192
            validation drives 1.96 -> 1.87 % clean, 3.91 -> 3.65 % under moving objects, 2.69 -> 2.48 % with
            illumination changes; docs/RESULTS.md, seventeenth session); ``None`` (default) = off (handheld
            rigs and drones violate it).
        nonholonomic_vertical_std: [m/s] that constraint's vertical 1-sigma (``None`` = ``nonholonomic_std``; needs
            it). The constraint's noise is white per frame while a car's heave is a correlated motion that the IMU
            follows: with 0.1 m/s on both axes the vertical relative motion's covariance came out 1.3x its error on
            the validation drives (camera + IMU mean (e/sigma)^2 0.76); the wheeled profile's 0.08 makes it 0.98, the
            RPE within 0.03 points (docs/RESULTS.md, twenty-ninth session).
        gnss_nonholonomic_vertical_std: [m/s] the same for the GNSS-aided filter (``None`` = the camera + IMU
            filter's): the wheeled profile's 0.04 makes the published filter's validation mean (e/sigma)^2 0.97
            (0.72 with 0.1).
        visual_translation: the translation of the visual measurement: ``tracks`` (default), Lucas-Kanade
            tracks of the previous frame lifted with this frame's predicted depth,
            rotated by the gyro, the translation solved robustly (``geometry.tracks``; the pose net's
            translation where the tracks fail or the IMU does not cover the interval), or ``pose_net``
            (the pose net's translation, the paper's). Measured in docs/RESULTS.md (eleventh session:
            camera + IMU RPE 14-16 % -> 2.5-4.1 % of the step on unseen car drives; twelfth session, with an
            unbiased tracker: 2.4-3.7 %); ~5 ms per pair at 320x96 (``benchmarks.bench_tracks``: 4.7 ms).
        tracks_rel_sigma: the tracks' translation error the filter is told, three relative 1-sigmas of the
            step (along it, sideways across it, up/down across it), added to the residuals' part
            (``geometry.tracks.TrackOptions``: ``depth_rel_sigma``, ``cross_rel_sigma``,
            ``cross_y_rel_sigma``). White-noise equivalents of errors correlated from frame to frame, measured
            per rig with ``python -m benchmarks.tracks_noise`` on validation drives (its "to configure" line);
            the default is the twelfth session's (it holds on the held-out street world too; docs/RESULTS.md,
            twenty-sixth session).
        online_scale: the depth net's scale on this drive measured at run time (``estimator.online_scale``)
            and, once its relative 1-sigma is at most ``online_scale_apply_std``, multiplied into the
            published depth and the filter's visual translation: ``imu`` by free-scale visual-inertial
            alignment of windows of the tracks' translations against the IMU; ``gnss`` by the distance the
            GNSS speed integrates to over windows of the tracks' translations (while GNSS arrives); ``off``;
            ``auto`` (default) = ``imu`` for a checkpoint trained with ``velocity_source: imu`` (the IMU its
            scale was learned from measures it here too; on drone / handheld test drives mean |1 - scale|
            0.128 -> 0.038), ``off`` for any other. ``gnss`` is not automatic: on the shipped model's own
            world it cost 0.003 metric AbsRel, on held-out streets it gained 0.027 (fifteenth session).
            Needs ``visual_translation: tracks`` and ``vg_init: alignment``. Measured: docs/RESULTS.md.
        online_scale_window_s: [s] span of one alignment window (the newest intervals).
        online_scale_every: [frames] intervals between two window solves (windows overlap when it is
            shorter than the window). online_scale_apply_std: relative 1-sigma at which the estimate is applied.
        online_scale_min_condition: the excitation a window's solve needs (``align_visual_inertial``'s
            ``condition``): drone and handheld windows reach 17-64 (most above 20), a car's at most 15, and
            those car windows gave s = 2.0-2.8 with a stated 1-sigma of 7 % (fifteenth session, RESULTS.md).
        online_scale_max_window_std: largest relative 1-sigma of a window that is used (others are
            counted as rejected: weak excitation, e.g. a car at steady speed).
        online_scale_walk: [1/sqrt(s)] random walk of the log-scale between windows.
        nonholonomic_yaw_std: [rad] 1-sigma of the unobserved yaw between base_link's x axis and the
            direction of travel (mounting, calibration, slip) while that constraint is on: a real car's is
            a few tenths of a degree and steady, which the constraint, applied every frame as white noise,
            cannot average away. The published covariances consider it: each relative motion's translation
            gets ``std^2 s s^T`` with s its sensitivity to that yaw, measured by a shadow filter with the
            constraint turned a little (``Estimator._yaw_sensitivity``; a third to a half of ``|t|`` sideways
            when tracks see the direction of travel), and the odometry's position ``std^2 q q^T``
            (``q = z x p``, the cross-track drift of a constant yaw over the distance). 0 = off. With
            ``nonholonomic_yaw_estimate`` it is the prior 1-sigma of that yaw instead.
        nonholonomic_yaw_estimate: learn that yaw online from the tracks' direction of travel
            (``estimator.mount_yaw``; needs ``visual_translation: tracks``): the constraint turns by the
            estimate and the covariances consider only its remaining 1-sigma.
        nonholonomic_yaw_walk: [rad/sqrt(s)] random walk of the estimated yaw (slip that varies over seconds).
        odom_scale_std, gnss_odom_scale_std: relative 1-sigma of the correlated (scale-like) part of the
            odometry's translation error, without / with GNSS speed: the published pose covariance adds
            ``s^2 p p^T`` (p: position since the origin) to the chained per-frame covariance, so it grows
            with the distance like the drift (chosen on the validation drive, docs/EKF.md). 0 = off.
        gravity_align_odom: start ``odom`` gravity-aligned (z up, REP 103) from the first gravity
            estimate, yaw 0; otherwise ``odom`` = the first ``base_link`` pose.
        seed: RNG seed of the ``"random"`` model.
        random_preset: ``nets.preset_config`` name of the ``"random"`` model (``cpu`` | ``paper``).
    """

    checkpoint: str | None = None
    device: str = "auto"
    precision: str = "auto"
    backend: str = "auto"
    parallel_nets: str = "auto"
    channels_last: bool | None = None
    input_size: tuple[int, int] | None = None
    depth_at_input_resolution: bool = True
    max_output_depth_m: float | None = None

    T_cb: np.ndarray = field(default_factory=_eye4)
    T_base_imu: np.ndarray = field(default_factory=_eye4)
    time_offset_ns: int = 0
    imu_noise: ImuNoise = field(default_factory=ImuNoise)

    imu_buffer_len: int = 4096
    max_pending_frames: int = 4
    frame_wait_timeout_s: float = 0.1
    imu_absent_s: float = 0.5
    max_imu_gap_s: float = 0.05
    reset_on_backwards_jump: bool = True
    backwards_jump_s: float = 0.5
    long_gap_s: float = 1.0

    vg_init: str = "alignment"
    align_window_s: float = 2.0
    align_max_window_s: float = 3.0
    align_fix_scale: float | None = 1.0
    align_min_condition: float = 10.0
    align_smooth_min_intervals: int = 0
    nis_gate: float | None = None
    pose_scale_std: float = 0.2
    pose_var_scale: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    pose_noise_adapt: bool = True
    pose_noise_window: float = 10.0
    pose_noise_warmup: int = 10
    pose_noise_settle: int = 2
    ekf_backend: str = "numpy"
    p0_vel_var: float = 1.0
    p0_grav_var: float = 1e-4
    p0_bias_gyro_var: float = 1e-8
    p0_bias_accel_var: float = 1e-2
    unmodelled_accel: float = 0.3
    use_gnss: bool = True
    baselines: bool = False
    gnss_vertical: bool = True
    gnss_time_offset_ns: int = 0
    gnss_min_speed_m_s: float = 1.0
    gnss_gate: float | None = 10.83
    gnss_var_floor: float = 1e-4
    gnss_unmodelled_accel: float | None = 0.5
    gnss_pose_scale_std: float | None = None
    gnss_refine_alignment: bool = True
    gnss_nis_gate: float | None = 22.46
    nonholonomic_std: float | None = None
    nonholonomic_yaw_std: float = 0.0
    nonholonomic_yaw_estimate: bool = False
    nonholonomic_yaw_walk: float = 0.0
    nonholonomic_vertical_std: float | None = None
    gnss_nonholonomic_vertical_std: float | None = None
    visual_translation: str = "tracks"
    tracks_rel_sigma: tuple[float, ...] = TRACKS_REL_SIGMA
    online_scale: str = "auto"
    online_scale_window_s: float = 2.0
    online_scale_every: int = 10
    online_scale_min_condition: float = 20.0
    online_scale_apply_std: float = 0.05
    online_scale_max_window_std: float = 0.08
    online_scale_walk: float = 0.05
    odom_scale_std: float = 0.03
    gnss_odom_scale_std: float = 0.005
    gravity_align_odom: bool = True
    seed: int = 0
    random_preset: str = "cpu"

    def __post_init__(self) -> None:
        self.T_cb = np.asarray(self.T_cb, dtype=np.float64)
        self.T_base_imu = np.asarray(self.T_base_imu, dtype=np.float64)
        if self.input_size is not None:
            self.input_size = (int(self.input_size[0]), int(self.input_size[1]))
        if isinstance(self.imu_noise, dict):
            self.imu_noise = ImuNoise(**self.imu_noise)
        self._coerce_numbers()
        self.validate()

    def _coerce_numbers(self) -> None:
        """Number fields given as text become numbers: YAML 1.1 (PyYAML, ROS parameter files) reads
        ``1e-4`` without a dot as the string "1e-4". Text that is no number is a clear error here,
        instead of a failure deep in the filter."""
        for f in dataclasses.fields(self):
            kind = str(f.type).replace(" ", "")
            if kind not in ("float", "float|None", "int", "int|None"):
                continue
            value = getattr(self, f.name)
            if not isinstance(value, str):
                continue
            try:
                number = float(value)
            except ValueError:
                raise EstimatorConfigError(
                    f"{f.name} must be a number, got the text {value!r}: write it as a number (e.g. 1.0e-4)"
                ) from None
            setattr(self, f.name, int(number) if kind.startswith("int") and number.is_integer() else number)

    def validate(self) -> None:
        """Raise :class:`EstimatorConfigError` naming the first bad value and what is allowed."""
        _choice("device", self.device, DEVICES)
        _choice("precision", self.precision, PRECISIONS)
        _choice("backend", self.backend, BACKENDS)
        _choice("parallel_nets", self.parallel_nets, PARALLEL_NETS)
        _choice("vg_init", self.vg_init, VG_INITS)
        _choice("ekf_backend", self.ekf_backend, EKF_BACKENDS)
        _choice("visual_translation", self.visual_translation, VISUAL_TRANSLATIONS)
        _choice("online_scale", self.online_scale, ONLINE_SCALES)
        if self.online_scale in ("imu", "gnss") and (self.visual_translation != "tracks"
                                                     or self.vg_init != "alignment"):
            raise EstimatorConfigError(
                f"online_scale: {self.online_scale} measures the depth's scale from the tracks' translations: it "
                f"needs visual_translation: tracks and vg_init: alignment (got {self.visual_translation}, "
                f"{self.vg_init}); set online_scale: off or auto")
        if self.nonholonomic_yaw_estimate and not (self.nonholonomic_std and self.nonholonomic_yaw_std > 0
                                                   and self.visual_translation == "tracks"):
            raise EstimatorConfigError(
                "nonholonomic_yaw_estimate learns the no-side-slip constraint's yaw from the tracks' direction of "
                f"travel: it needs nonholonomic_std > 0 (got {self.nonholonomic_std}), nonholonomic_yaw_std > 0 as "
                f"its prior (got {self.nonholonomic_yaw_std}) and visual_translation: tracks (got "
                f"{self.visual_translation}); use config/estimator/wheeled_vehicle.yaml or turn it off")
        for name in ("nonholonomic_vertical_std", "gnss_nonholonomic_vertical_std"):
            v = getattr(self, name)
            if v is None:
                continue
            if not (np.isfinite(v) and v > 0):
                raise EstimatorConfigError(f"{name} must be a positive number or null, got {v}")
            if not self.nonholonomic_std:
                raise EstimatorConfigError(
                    f"{name} is the no-side-slip constraint's vertical 1-sigma: it needs nonholonomic_std > 0 (got "
                    f"{self.nonholonomic_std}); use config/estimator/wheeled_vehicle.yaml or set it to null")
        for name in ("online_scale_window_s", "online_scale_apply_std", "online_scale_max_window_std",
                     "online_scale_min_condition"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise EstimatorConfigError(f"{name} must be a positive number, got {value}")
        if int(self.online_scale_every) < 1:
            raise EstimatorConfigError(f"online_scale_every must be >= 1 frame, got {self.online_scale_every}")
        if not (np.isfinite(self.online_scale_walk) and self.online_scale_walk >= 0):
            raise EstimatorConfigError(f"online_scale_walk must be >= 0 [1/sqrt(s)], got {self.online_scale_walk}")
        _check_rigid("T_cb", self.T_cb)
        _check_rigid("T_base_imu", self.T_base_imu)
        if self.input_size is not None and (min(self.input_size) < 32 or any(s % 32 for s in self.input_size)):
            raise EstimatorConfigError(
                f"input_size must be (H, W) multiples of 32 (the encoder's stride), got {self.input_size}"
            )
        for name in ("imu_buffer_len", "max_pending_frames"):
            if int(getattr(self, name)) < 1:
                raise EstimatorConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        positive = (
            "frame_wait_timeout_s", "imu_absent_s", "max_imu_gap_s", "backwards_jump_s", "long_gap_s",
            "p0_vel_var", "p0_grav_var", "p0_bias_gyro_var", "p0_bias_accel_var",
        )
        for name in positive:
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise EstimatorConfigError(f"{name} must be a positive finite number, got {value}")
        if self.align_max_window_s < self.align_window_s or not self.align_window_s > 0:
            raise EstimatorConfigError(
                f"need 0 < align_window_s <= align_max_window_s, got {self.align_window_s}, {self.align_max_window_s}"
            )
        for name in ("align_fix_scale", "nis_gate", "gnss_gate", "nonholonomic_std", "gnss_nis_gate"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise EstimatorConfigError(f"{name} must be a positive number or null, got {value}")
        for name in ("pose_scale_std", "gnss_pose_scale_std"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and 0 <= value < 1):
                raise EstimatorConfigError(f"{name} must be in [0, 1) (relative), got {value}")
        for name in ("gnss_min_speed_m_s", "gnss_unmodelled_accel", "odom_scale_std", "gnss_odom_scale_std",
                     "nonholonomic_yaw_std", "nonholonomic_yaw_walk"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise EstimatorConfigError(f"{name} must be >= 0, got {value}")
        if not (np.isfinite(self.gnss_var_floor) and self.gnss_var_floor > 0):
            raise EstimatorConfigError(f"gnss_var_floor must be > 0 ((m/s)^2), got {self.gnss_var_floor}")
        self.tracks_rel_sigma = tuple(float(x) for x in self.tracks_rel_sigma)
        if len(self.tracks_rel_sigma) != 3 or not all(np.isfinite(x) and 0 <= x < 1 for x in self.tracks_rel_sigma):
            raise EstimatorConfigError(
                "tracks_rel_sigma needs 3 relative 1-sigmas in [0, 1) [along, sideways, vertical] of the step, got "
                f"{list(self.tracks_rel_sigma)}: measure them with python -m benchmarks.tracks_noise"
            )
        self.pose_var_scale = tuple(float(x) for x in self.pose_var_scale)
        if len(self.pose_var_scale) != 6 or not all(np.isfinite(x) and x > 0 for x in self.pose_var_scale):
            raise EstimatorConfigError(
                f"pose_var_scale needs 6 positive factors [rx, ry, rz, tx, ty, tz], got {list(self.pose_var_scale)}"
            )
        if not (np.isfinite(self.pose_noise_window) and self.pose_noise_window >= 1):
            raise EstimatorConfigError(f"pose_noise_window must be >= 1 frame, got {self.pose_noise_window}")
        if int(self.pose_noise_warmup) != self.pose_noise_warmup or self.pose_noise_warmup < 1:
            raise EstimatorConfigError(f"pose_noise_warmup must be an integer >= 1, got {self.pose_noise_warmup}")
        self.pose_noise_warmup = int(self.pose_noise_warmup)
        if int(self.pose_noise_settle) != self.pose_noise_settle or self.pose_noise_settle < 0:
            raise EstimatorConfigError(f"pose_noise_settle must be an integer >= 0, got {self.pose_noise_settle}")
        self.pose_noise_settle = int(self.pose_noise_settle)
        n_smooth = self.align_smooth_min_intervals
        if isinstance(n_smooth, bool) or not isinstance(n_smooth, (int, float, np.integer, np.floating)) \
                or not np.isfinite(n_smooth) or int(n_smooth) != n_smooth or n_smooth < 0:
            raise EstimatorConfigError(
                f"align_smooth_min_intervals must be an integer >= 0 (0 = off), got {n_smooth!r}")
        self.align_smooth_min_intervals = int(n_smooth)
        if not (np.isfinite(self.align_min_condition) and self.align_min_condition >= 0):
            raise EstimatorConfigError(f"align_min_condition must be >= 0, got {self.align_min_condition}")
        if not (np.isfinite(self.unmodelled_accel) and self.unmodelled_accel >= 0):
            raise EstimatorConfigError(f"unmodelled_accel must be >= 0 (m/s^2/sqrt(Hz)), got {self.unmodelled_accel}")
        if self.max_output_depth_m is not None and not self.max_output_depth_m > 0:
            raise EstimatorConfigError(f"max_output_depth_m must be > 0 or None, got {self.max_output_depth_m}")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> EstimatorConfig:
        """Build from a plain dict (YAML / ROS parameters); unknown keys are rejected.

        ``T_cb`` may be 16 numbers (row-major) or a 4x4 nested list; ``imu_noise`` a dict of
        :class:`ImuNoise` fields; ``input_size`` ``[H, W]`` or ``None``/``[]``/``[0, 0]``.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise EstimatorConfigError(f"unknown estimator option(s) {unknown}; known options: {sorted(known)}")
        kwargs = dict(values)
        for name in ("T_cb", "T_base_imu"):
            if name in kwargs:
                arr = np.asarray(kwargs[name], dtype=np.float64)
                if arr.size != 16:
                    raise EstimatorConfigError(f"{name} needs 16 numbers (row-major 4x4), got {arr.size}")
                kwargs[name] = arr.reshape(4, 4)
        if "input_size" in kwargs:
            size = kwargs["input_size"]
            kwargs["input_size"] = None if not size or all(int(s) == 0 for s in size) else tuple(size)
        if isinstance(kwargs.get("imu_noise"), dict):
            noise_fields = {f.name for f in dataclasses.fields(ImuNoise)}
            bad = sorted(set(kwargs["imu_noise"]) - noise_fields)
            if bad:
                raise EstimatorConfigError(f"unknown imu_noise key(s) {bad}; known: {sorted(noise_fields)}")
            kwargs["imu_noise"] = ImuNoise(**kwargs["imu_noise"])
        try:
            return cls(**kwargs)
        except TypeError as err:
            raise EstimatorConfigError(f"bad estimator options: {err}") from err

    def to_dict(self) -> dict[str, Any]:
        """Plain, YAML/JSON-friendly dict (inverse of :meth:`from_dict`)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["T_cb"] = self.T_cb.reshape(-1).tolist()
        out["T_base_imu"] = self.T_base_imu.reshape(-1).tolist()
        out["imu_noise"] = dataclasses.asdict(self.imu_noise)
        out["input_size"] = list(self.input_size) if self.input_size is not None else None
        out["pose_var_scale"] = list(self.pose_var_scale)
        out["tracks_rel_sigma"] = list(self.tracks_rel_sigma)
        return out


def _check_rigid(name: str, T: np.ndarray) -> None:
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise EstimatorConfigError(f"{name} must be a finite 4x4 matrix, got shape {T.shape}")
    rot = T[:3, :3]
    orthonormal = np.abs(rot @ rot.T - np.eye(3)).max() <= 1e-4 and np.linalg.det(rot) > 0
    if not orthonormal or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise EstimatorConfigError(
            f"{name} must be a rigid transform: orthonormal rotation with det +1 and last row [0, 0, 0, 1]"
        )


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise EstimatorConfigError(f"{name} must be one of {list(allowed)}, got {value!r}")


def read_estimator_yaml(path: str | Path) -> dict[str, Any]:
    """The EstimatorConfig fields in a YAML file (``dynadepth replay --config``, ``eval --estimator-config``).

    Only reads and type-checks the mapping; :meth:`EstimatorConfig.from_dict` validates the fields.
    """
    from dynadepth_core.files import read_yaml_mapping

    return read_yaml_mapping(path, "estimator config", EstimatorConfigError,
                             "of EstimatorConfig fields (docs/ESTIMATOR.md)")
