"""Per-axis calibration of the pose net's learned covariance, from sensors only (issue #18 point 3).

The pose net's six variances are trained through the EKF's gain (paper Sec. 3.2), which shapes
their *ratios* to the IMU prior but not their absolute calibration per axis. After training we fit
one factor per axis ``k_i`` (``ModelConfig.pose_cov_scale``) on the validation bags, against a
reference that needs no ground truth: the IMU-propagated relative pose of the same interval with
the training velocity source (GNSS speed + vehicle model, :mod:`.velocity`), whose own covariance
``C_ref`` the filter propagates. Per interval and axis the residual ``r = xi_net - xi_ref``
(rotation vector and translation, camera axes) has variance ``k_i sigma_net,i^2 + C_ref,ii``; we
choose ``k_i`` so that a fraction 0.683 (Gaussian 1 sigma) of ``r^2 <= k_i sigma_net^2 + C_ref``
(quantile matching is robust to the heavy tails of a pose net's errors, unlike a mean of squares).
Where the reference's stated variance alone already covers 68.3 % of the residuals
(``reference_dominates``: the statement is conservative there, e.g. the vehicle model's side-slip
noise on a car that does not slip), ``k_i`` is fitted with the reference error taken as zero: the
residual's variance is the net's plus the reference's, so this is an upper bound on the net's error
from the sensors alone. (Until 2026-12-18 such an axis kept factor 1, i.e. its trained ~0.11 m sigma
against residuals of 3-30 mm, and the run-time filter needed a hand-fitted correction.)

The gyro makes the rotation reference far better than the net, so rotation is calibrated well;
the translation reference is good along the motion (GNSS speed) and limited across it by the
vehicle model's ``nhc`` noise.

**The depth net's level** (``ModelConfig.depth_scale``, :func:`depth_level_residuals`, :func:`fit_depth_scale`;
the thirtieth session, docs/TRAINING.md "The depth level from sensors"): the photometric losses are blind to a
common scale of depth and translation, so a trained net's level is whatever the IMU and GNSS terms left it at:
the twenty-fourth and twenty-fifth sessions' runs landed between -2.7 % and +0.1 % on the same validation drives,
and a car's camera + IMU odometry takes that level whole (a car's IMU does not observe it). On the validation bags
the translation from image tracks lifted with the net's depth and turned by the gyro (what the estimator's
visual measurement is) is compared with the same interval's translation from the IMU propagated from the GNSS
speed (the reference above; no ground truth); the factor is ``exp(-median log(|t_tracks| / |t_ref|))``.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dynadepth_core.nets.model import DEPTH_SCALE_RANGE
from dynadepth_core.training.errors import TrainingError

TARGET_FRACTION = 0.6827
LEVEL_MIN_STEP_M = 0.2  # intervals whose reference step is shorter carry no level (a car standing still)
K_RANGE = (1e-3, 1e3)
AXES = ("rx", "ry", "rz", "tx", "ty", "tz")


def fit_scale(r2: np.ndarray, var_net: np.ndarray, var_ref: np.ndarray, target: float = TARGET_FRACTION) -> float:
    """The factor k with ``mean(r2 <= k var_net + var_ref) = target`` (bisection in log k), clipped to K_RANGE."""
    def frac(k: float) -> float:
        return float(np.mean(r2 <= k * var_net + var_ref))

    lo, hi = np.log(K_RANGE[0]), np.log(K_RANGE[1])
    if frac(np.exp(lo)) >= target:
        return float(np.exp(lo))
    if frac(np.exp(hi)) < target:
        return float(np.exp(hi))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if frac(float(np.exp(mid))) >= target:
            hi = mid
        else:
            lo = mid
    return float(np.exp(hi))


def sensor_reference(opts: Any, batch: Any, noise: Any) -> tuple[Any, torch.Tensor]:
    """The "next" interval's sensor reference of a batch: the IMU propagated (float64) from the velocity source's
    v, g and their covariances (GNSS speed + vehicle model), no visual update. Returns (the filter's result,
    ``valid`` (B,) bool: intervals that have a reference)."""
    from dynadepth_core.ekf.config import initial_covariance
    from dynadepth_core.ekf.fusion import run_filter
    from dynadepth_core.training.step import select_vg
    from dynadepth_core.training.velocity import prior_covariance

    prior = select_vg(opts, batch, None, "next")
    dt = torch.float64
    P0 = prior_covariance(initial_covariance(opts.ekf, batch.T_cb.shape[0], dt), prior)
    ref = run_filter(batch.next.imu().to(dtype=dt), batch.T_cb.to(dt), prior.v.to(dt), prior.g.to(dt), noise,
                     None, None, None, P0=P0, config=opts.ekf)
    return ref, prior.valid


@torch.no_grad()
def sensor_residuals(model: Any, dataset: Any, opts: Any, noise: Any, batch_size: int = 16) -> dict[str, np.ndarray]:
    """Residuals of the pose net against the sensor reference over ``dataset`` ("next" intervals).

    Returns ``r2 (M, 6)``, ``var_net (M, 6)`` (uncalibrated), ``var_ref (M, 6)``.
    """
    from dynadepth_core.data.sample import collate
    from dynadepth_core.geometry.so3 import so3_log
    from dynadepth_core.training.step import pose_derotation

    model.eval()
    out: dict[str, list[np.ndarray]] = {"r2": [], "var_net": [], "var_ref": []}
    scale = model.pose_net.cov_scale.clone()
    model.pose_net.cov_scale.fill_(1.0)
    try:
        for i in range(0, len(dataset), batch_size):
            batch = collate([dataset[j] for j in range(i, min(i + batch_size, len(dataset)))])
            imgs = batch.images.float()
            rot = pose_derotation(model, batch)
            K, R_ab = (rot[0], rot[2]) if rot is not None else (None, None)
            pose, _ = model.pose_with_vg(*model.pose_pair(imgs[:, 1], imgs[:, 2], K, R_ab))
            ref, ok = sensor_reference(opts, batch, noise)
            dt = torch.float64
            T_ref = ref.T_ck_ck1_prior
            xi_ref = torch.cat((so3_log(T_ref[:, :3, :3]), T_ref[:, :3, 3]), -1)
            xi_net = torch.cat((pose.phi, pose.trans), -1).to(dt)
            r = (xi_net - xi_ref)[ok]
            out["r2"].append((r * r).numpy())
            out["var_net"].append(torch.diagonal(pose.cov, dim1=-2, dim2=-1)[ok].double().numpy())
            out["var_ref"].append(torch.diagonal(ref.cov_pose_prior, dim1=-2, dim2=-1)[ok].numpy())
    finally:
        model.pose_net.cov_scale.copy_(scale)
    if not out["r2"]:
        raise TrainingError("no validation interval with a sensor reference (GNSS speed) to calibrate on")
    return {k: np.concatenate(v) for k, v in out.items()}


@torch.no_grad()
def depth_level_residuals(model: Any, dataset: Any, opts: Any, noise: Any,
                          batch_size: int = 16) -> dict[str, np.ndarray]:
    """``log(|t_tracks| / |t_ref|)`` per "next" interval of ``dataset`` with a sensor reference step of at least
    ``LEVEL_MIN_STEP_M``: ``t_tracks`` from :func:`geometry.tracks.pair_translation` (frame k+1's depth from
    ``model``, the gyro's rotation), ``t_ref`` the IMU propagated from the velocity source (GNSS speed + vehicle
    model) as in :func:`sensor_residuals`. Returns ``log_ratio (M,)``, ``bag_index (M,)``, ``ref_step_m (M,)``
    and ``intervals`` (how many had a reference at all)."""
    from dynadepth_core.data.sample import collate
    from dynadepth_core.geometry.tracks import pair_translation
    from dynadepth_core.training.step import gyro_rotation_c

    model.eval()
    ratios: list[float] = []
    bags: list[int] = []
    steps: list[float] = []
    referenced = 0
    for i in range(0, len(dataset), batch_size):
        batch = collate([dataset[j] for j in range(i, min(i + batch_size, len(dataset)))])
        imgs = batch.images.float()
        K = batch.K.float()
        depth = model.predict_depth(imgs[:, 2], K)[:, 0].numpy()
        R = gyro_rotation_c(batch.T_cb.float(), batch.next.delta_R).double().numpy()
        ref, ok = sensor_reference(opts, batch, noise)
        ref_step = torch.linalg.norm(ref.T_ck_ck1_prior[:, :3, 3], dim=-1).numpy()
        valid = ok.numpy()
        for b in range(imgs.shape[0]):
            if not valid[b]:
                continue
            referenced += 1
            if not ref_step[b] >= LEVEL_MIN_STEP_M:
                continue
            est = pair_translation(imgs[b, 1].numpy(), imgs[b, 2].numpy(), depth[b], K[b].double().numpy(), R[b], "b")
            if est is None:
                continue
            ratios.append(float(np.log(np.linalg.norm(est.t) / ref_step[b])))
            bags.append(int(batch.bag_index[b]))
            steps.append(float(ref_step[b]))
    return {"log_ratio": np.asarray(ratios), "bag_index": np.asarray(bags, dtype=np.int64),
            "ref_step_m": np.asarray(steps), "intervals": np.asarray(referenced)}


def fit_depth_scale(res: dict[str, np.ndarray], current: float = 1.0, min_intervals: int = 20) -> dict[str, Any]:
    """The ``depth_scale`` that makes the median tracks' step equal the sensors' (``current`` times
    ``exp(-median log_ratio)``), with the per-bag medians and the spread. Raises :class:`TrainingError` with
    fewer than ``min_intervals`` usable intervals (too few to state a level)."""
    r = np.asarray(res["log_ratio"], dtype=np.float64)
    r = r[np.isfinite(r)]
    if len(r) < min_intervals:
        raise TrainingError(f"only {len(r)} validation intervals with tracks and a moving sensor reference "
                            f"(GNSS speed; steps of at least {LEVEL_MIN_STEP_M} m): need {min_intervals} to fit the "
                            "depth level: add validation drives that move (the recipe's level_val), or calibrate "
                            "without the level (dynadepth calibrate --no-depth-level; depth_level=False)")
    med = float(np.median(r))
    factor = float(current * np.exp(-med))
    if not DEPTH_SCALE_RANGE[0] <= factor <= DEPTH_SCALE_RANGE[1]:
        raise TrainingError(f"the tracks' steps are {np.exp(med):.3g}x the sensors' (a depth scale of {factor:.3g}, "
                            f"outside {DEPTH_SCALE_RANGE}): the bags' camera or IMU/GNSS does not match the model's, "
                            "or the net has not learned a depth; check the validation bags")
    bags = np.asarray(res["bag_index"])
    per_bag = {int(b): float(np.median(np.asarray(res["log_ratio"])[bags == b])) for b in np.unique(bags)}
    return {
        "depth_scale": factor,
        "level_before_pct": float(100.0 * np.expm1(med)),
        "level_per_bag_pct": {str(k): float(100.0 * np.expm1(v)) for k, v in per_bag.items()},
        "spread_pct": float(100.0 * 1.4826 * np.median(np.abs(r - med))),
        "intervals": len(r),
        "intervals_referenced": int(res["intervals"]),
        "method": "median of log(|t_tracks| / |t_ref|): image tracks lifted with the depth net's depth and turned by "
                  "the gyro against the IMU propagated from the GNSS speed + vehicle model (no ground truth)",
    }


def calibrate(res: dict[str, np.ndarray]) -> dict[str, Any]:
    """Per-axis factors and the 1-sigma fractions against the sensor reference before/after."""
    ref_dominates = np.mean(res["r2"] <= res["var_ref"], axis=0) >= TARGET_FRACTION
    # where the stated reference variance alone covers the residuals it is conservative: bound the net's
    # error by the whole residual (reference error taken as zero)
    k = [fit_scale(res["r2"][:, i], res["var_net"][:, i],
                   np.zeros_like(res["var_ref"][:, i]) if ref_dominates[i] else res["var_ref"][:, i])
         for i in range(6)]
    kk = np.asarray(k)
    before = np.mean(res["r2"] <= res["var_net"] + res["var_ref"], axis=0)
    after = np.mean(res["r2"] <= kk * res["var_net"] + res["var_ref"], axis=0)
    after_bound = np.mean(res["r2"] <= kk * res["var_net"], axis=0)
    return {
        "pose_cov_scale": k,
        "axes": list(AXES),
        "intervals": int(res["r2"].shape[0]),
        "fraction_within_1sigma_vs_sensors_before": before.tolist(),
        "fraction_within_1sigma_vs_sensors_after": after.tolist(),
        "fraction_within_1sigma_of_net_alone_after": after_bound.tolist(),
        "reference_dominates": ref_dominates.tolist(),
        "method": "quantile matching against the IMU + GNSS-speed + vehicle-model prior (no ground truth); "
                  "where the prior's stated variance alone covers 68.3 % of the residuals, against the "
                  "residual alone (an upper bound on the net's error)",
    }


def calibrate_run(run_dir: Path, val_bags: list[Path], out_name: str = "calibrated.pt",
                  depth_level: bool = True, level_bags: list[Path] | None = None) -> dict[str, Any]:
    """Fit ``pose_cov_scale`` (and, with ``depth_level``, ``depth_scale``) for ``run_dir/checkpoints/last.pt``
    and write ``out_name`` beside it (:func:`calibrate_checkpoint`)."""
    src = run_dir / "checkpoints" / "last.pt"
    if not src.exists():
        raise TrainingError(f"{src} does not exist: train first")
    return calibrate_checkpoint(src, val_bags, run_dir / "checkpoints" / out_name, depth_level, level_bags=level_bags)


def calibrate_checkpoint(src: Path, val_bags: list[Path], dst: Path, depth_level: bool = True,
                         min_level_intervals: int = 20, level_bags: list[Path] | None = None) -> dict[str, Any]:
    """The sensor-only calibrations of the checkpoint ``src``, written to ``dst`` (atomic): first the depth
    level (``depth_level``, on ``level_bags``, by default ``val_bags``: :func:`fit_depth_scale`, stored as
    ``model_config.depth_scale`` and ``meta.depth_level_calibration``), then the pose net's per-axis covariance
    on ``val_bags`` (:func:`calibrate`, stored as ``pose_cov_scale`` and ``meta.cov_calibration``). A net that is
    not focal-normalised has a level per camera (and image pipeline): give ``level_bags`` of the camera it
    will run with. Returns the covariance result with the level's under ``"depth_level"`` (None when not
    fitted)."""
    import dataclasses

    from dynadepth_core.imu.config import load_imu_noise
    from dynadepth_core.imu.types import ImuNoise
    from dynadepth_core.training.checkpoint import atomic_torch_save, model_from_checkpoint_dict, read_checkpoint
    from dynadepth_core.training.config import config_from_dict
    from dynadepth_core.training.data import open_bag_dataset
    from dynadepth_core.training.trainer import step_options

    if not Path(src).exists():
        raise TrainingError(f"{src} does not exist: train first, or name a checkpoint that does")
    ckpt = read_checkpoint(Path(src))
    model, _ = model_from_checkpoint_dict(ckpt, str(src))
    tc = ckpt.get("train_config") or {}
    cfg = config_from_dict(copy.deepcopy(tc), str(src))
    if cfg.method.velocity_source != "gnss":
        raise TrainingError("the sensor-only calibrations need velocity_source 'gnss' (a speed reference)")
    opts = step_options(cfg)
    noise = load_imu_noise(cfg.data.imu_noise_file) if cfg.data.imu_noise_file else ImuNoise()
    ds = open_bag_dataset([str(b) for b in val_bags], cfg.model.height, cfg.model.width, cfg.data.time_offset_ns,
                          cfg.data.max_imu_gap_s, with_gt=False, topics=cfg.data.topics)
    level = None
    model_config = dict(ckpt["model_config"])
    if depth_level:
        lds = ds if level_bags is None else open_bag_dataset(
            [str(b) for b in level_bags], cfg.model.height, cfg.model.width, cfg.data.time_offset_ns,
            cfg.data.max_imu_gap_s, with_gt=False, topics=cfg.data.topics)
        level = fit_depth_scale(depth_level_residuals(model, lds, opts, noise), float(model.cfg.depth_scale),
                                min_level_intervals)
        level["bags"] = [Path(b).name for b in (level_bags or val_bags)]
        model.cfg = dataclasses.replace(model.cfg, depth_scale=level["depth_scale"])
        model_config["depth_scale"] = level["depth_scale"]
    result = calibrate(sensor_residuals(model, ds, opts, noise))
    ckpt = dict(ckpt)
    ckpt["model_config"] = {**model_config, "pose_cov_scale": result["pose_cov_scale"]}
    meta = dict(ckpt.get("meta") or {})
    meta["cov_calibration"] = result
    if level is not None:
        meta["depth_level_calibration"] = level
    ckpt["meta"] = meta
    atomic_torch_save(ckpt, Path(dst))
    return {**result, "depth_level": level}
