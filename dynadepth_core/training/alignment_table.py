"""``velocity_source: imu``: v and g from visual-inertial alignment over long windows (issue #18).

No speed sensor: the metric scale comes from the IMU alone. Every ``refresh_every`` steps the trainer
runs the current pose net (no gradient) over every training interval, and for each bag solves the
linear alignment (:func:`dynadepth_core.imu.alignment.align_visual_inertial`: VINS-Mono Sec. V-B /
Martinelli, errors-in-variables form weighted by the pose net's covariance) over sliding windows of
``window`` intervals. Each window yields per-frame velocities (metric: the IMU fixes the scale),
gravity and their covariances; windows the solver calls ill-conditioned (``ok = False``: constant
velocity, too little excitation) are skipped and counted. A frame's v and g are the
information-weighted mean over the good windows that contain it. Samples whose frames no good
window covers get ``valid = False`` and the IMU terms skip them (``training.step``).

Why a table and not a differentiable solve per step: scale is only observable over seconds (issue
#18's measurements: ~1.5 % at 1 s on handheld motion, ~4 % at 4 s on cars even with a perfect
IMU), far longer than a training triplet, and a per-step solve over 40 frames would multiply the
pose-net cost by 40. No gradient flows through the alignment: it is a slowly refreshed target, like
the GNSS speed of the ``gnss`` source. Before the first refresh with good windows (a random pose net
gives none) the model trains on the vision terms alone.

**Per-axis gains** (``axis_gains``, ``method.align_axis_gains``). One scale per window is set by the
axis the IMU sees best (a drone's sideways weave); a pose net that is right sideways and too long
along the track then hands its forward/sideways ratio to the per-frame velocities, and the IMU warp
to the depth (issue #18, the sixth and seventh sessions' probes). With it, each refresh first solves
every window's scale per camera axis (``imu.alignment.align_axis_scales``), pools their ratios over
all good windows of all bags (``pool_axis_gains``: a few hundred windows, where one window's forward
scale is weak), multiplies the net's translations (and their covariance) by those gains, and only
then solves the windows for the table. The gains are in the refresh's statistics.

**The speed level's uncertainty** (``speed_sigma``, ``method.align_speed_sigma``). The IMU observes the
velocity's changes; its level over a window comes from the net's mean translation times the window's
scale. A net whose translation along the track is offset (it predicts roughly the drive's average
forward step: the ninth session measured a slope of 0.11-0.60 against the true forward step) hands
the table a level error the solver's covariance cannot contain: against the truth of four training
drives its forward velocity had (e/sigma)^2 = 30. ``speed_sigma^2 v v^T`` on each frame's covariance is
that unknown scale of the velocity along itself; 0.2 brought the per-axis (e/sigma)^2 to 0.7 / 1.6 / 1.3
there (docs/TRAINING.md), and the training EKF then weighs the pose net's translation against it.

**Geometric translations** (``translation="tracks"``, ``method.align_translation``). The pose net's
translation along the track hardly follows the true forward step (the ninth session: a slope of
0.11-0.60, an intercept near the drive's mean step), and the window's scale then turns that flattened
profile into a velocity level the IMU cannot check. With ``tracks`` the refresh also runs the depth net
on each triplet's middle frame and measures each interval's translation from Lucas-Kanade tracks lifted
with that depth and rotated by the gyro (:mod:`dynadepth_core.geometry.tracks`): a slope of 0.97-1.07
against the true forward step on the same drives (tenth session). Its scale is the depth's, which the
window's scale absorbs; the rotation and its covariance stay the pose net's. An interval whose tracks
fail keeps the pose net's translation and is counted (``track_fallbacks``).

The table is saved in the checkpoint, so ``--resume`` continues exactly.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from dynadepth_core.data.sample import Sample, VgPrior, collate
from dynadepth_core.geometry.tracks import TRANSLATION_SOURCES, pair_translation, with_translation_cov
from dynadepth_core.training.errors import TrainingError


@dataclass
class AlignmentStats:
    """What one refresh did: windows tried / good, skip reasons, scale statistics of good windows."""

    windows: int = 0
    good: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    scales: list[float] = field(default_factory=list)
    frames_covered: int = 0
    frames_total: int = 0
    gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gain_windows: int = 0
    track_intervals: int = 0
    track_fallbacks: int = 0

    def summary(self) -> dict[str, Any]:
        """JSON-able summary (logged and stored in the checkpoint)."""
        sc = np.asarray(self.scales) if self.scales else np.full(1, np.nan)
        return {
            "windows": self.windows, "good": self.good, "skipped": dict(self.skipped),
            "scale_median": float(np.median(sc)), "scale_iqr": float(np.subtract(*np.percentile(sc, [75, 25]))),
            "frames_covered": self.frames_covered, "frames_total": self.frames_total,
            "gains": [float(x) for x in self.gains], "gain_windows": self.gain_windows,
            "track_intervals": self.track_intervals, "track_fallbacks": self.track_fallbacks,
        }


class AlignmentTable:
    """Per (bag, frame) velocity/gravity in that frame's camera axes from windowed alignment.

    window, stride: intervals per window and between window starts; min_condition: the solver's
    ``ok`` threshold (see ``imu.alignment``); batch_size: pose-net batch while refreshing; reweight:
    the solver's rounds of per-axis visual noise estimation (``method.align_reweight``); axis_gains:
    correct the pose net's per-axis scale ratios before the solve (module docstring); speed_sigma: the
    relative 1-sigma of each velocity's level added to its covariance, ``speed_sigma^2 v v^T``
    (``method.align_speed_sigma``, module docstring); translation: ``pose_net`` (the net's translations)
    or ``tracks`` (geometric translations from tracks and the depth net, module docstring).
    """

    def __init__(self, window: int = 40, stride: int = 10, min_condition: float = 10.0, batch_size: int = 16,
                 reweight: int = 0, axis_gains: bool = False, speed_sigma: float = 0.0,
                 translation: str = "pose_net"):
        if window < 3 or stride < 1 or reweight < 0 or not speed_sigma >= 0:
            raise TrainingError(f"alignment window {window} / stride {stride} / reweight {reweight} / speed_sigma "
                                f"{speed_sigma}: use window >= 3, stride >= 1, reweight >= 0, speed_sigma >= 0")
        if translation not in TRANSLATION_SOURCES:
            raise TrainingError(f"alignment translation {translation!r}: use one of {TRANSLATION_SOURCES}")
        self.translation = translation
        self.speed_sigma = float(speed_sigma)
        self.window, self.stride, self.min_condition, self.batch_size = window, stride, min_condition, batch_size
        self.reweight = reweight
        self.axis_gains = axis_gains
        self.entries: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self.stats = AlignmentStats()

    # ------------------------------------------------------------------ refresh
    @torch.no_grad()
    def refresh(self, model: Any, dataset: Any) -> AlignmentStats:
        """Rebuild the table from ``model``'s pose net (and, for ``tracks``, its depth net) over
        ``dataset`` (BagDataset or its cache)."""
        from dynadepth_core.training.step import pose_derotation

        was_training = model.training
        model.eval()
        per_bag: dict[int, dict[int, dict[str, np.ndarray]]] = {}
        tracked = [0, 0]  # intervals measured by tracks, of which fell back to the net
        try:
            for i in range(0, len(dataset), self.batch_size):
                batch = collate([dataset[j] for j in range(i, min(i + self.batch_size, len(dataset)))])
                imgs = batch.images.float()
                rot = pose_derotation(model, batch)
                depth = (model.predict_depth(imgs[:, 1], batch.K.float())[:, 0].double().numpy()
                         if self.translation == "tracks" else None)
                for iv, (a, b), col in ((batch.prev, (0, 1), 0), (batch.next, (1, 2), 1)):
                    K, R_ab = (rot[0], rot[1 + col]) if rot is not None else (None, None)
                    pose, _ = model.pose_with_vg(*model.pose_pair(imgs[:, a], imgs[:, b], K, R_ab))
                    for r in range(imgs.shape[0]):
                        bag = int(batch.bag_index[r])
                        k = int(batch.frame_index[r, col])  # interval [k, k+1]
                        if depth is not None and k in per_bag.get(bag, {}):
                            continue  # an interval is in two triplets: measure it once
                        x = {
                            "phi": pose.phi[r].double().numpy(), "p": pose.trans[r].double().numpy(),
                            "cov": pose.cov[r].double().numpy(),
                            "dR": iv.delta_R[r].double().numpy(),
                            "alpha": iv.alpha[r].double().numpy(),
                            "beta": iv.beta[r].double().numpy(),
                            "dt": iv.dt[r].double().numpy(),
                            "T_cb": batch.T_cb[r].double().numpy(),
                        }
                        if depth is not None:
                            tracked[0] += 1
                            tracked[1] += not self._track_translation(x, imgs[r, a], imgs[r, b], depth[r],
                                                                      batch.K[r], "b" if col == 0 else "a")
                        per_bag.setdefault(bag, {})[k] = x
        finally:
            model.train(was_training)
        stats = self.build(per_bag)
        stats.track_intervals, stats.track_fallbacks = tracked
        return stats

    @staticmethod
    def _track_translation(x: dict[str, np.ndarray], img_a: torch.Tensor, img_b: torch.Tensor, depth: np.ndarray,
                           K: torch.Tensor, depth_in: str) -> bool:
        """Replace the interval ``x``'s translation (and its covariance block) by the tracks' estimate,
        with the gyro's rotation; False (``x`` unchanged) when the tracks give none."""
        R_cb = x["T_cb"][:3, :3]
        R_ab = R_cb @ x["dR"] @ R_cb.T  # the gyro's R_{c_a c_b}
        est = pair_translation(img_a.numpy(), img_b.numpy(), depth, K.double().numpy(), R_ab, depth_in, x["p"])
        if est is None:
            return False
        x["p"], x["cov"] = est.t, with_translation_cov(x["cov"], est.cov)
        return True

    def build(self, per_bag: dict[int, dict[int, dict[str, np.ndarray]]]) -> AlignmentStats:
        """The table from the pose net's intervals per bag (``{bag: {k: interval}}``, as :meth:`refresh`
        collects them: ``phi``, ``p``, ``cov`` of the net, ``dR``, ``alpha``, ``beta``, ``dt``, ``T_cb``)."""
        stats = AlignmentStats()
        if self.axis_gains:  # corrected copies: the caller's intervals stay as the net gave them
            gains, used = self._pooled_gains(per_bag)
            stats.gains, stats.gain_windows = (float(gains[0]), float(gains[1]), float(gains[2])), used
            DD = np.outer(np.r_[np.ones(3), gains], np.r_[np.ones(3), gains])
            per_bag = {b: {k: {**x, "p": x["p"] * gains, "cov": x["cov"] * DD} for k, x in ivs.items()}
                       for b, ivs in per_bag.items()}
        entries: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        for bag, intervals in per_bag.items():
            self._align_bag(bag, intervals, stats, entries)
        self.entries, self.stats = entries, stats
        return stats

    def _align_bag(
        self, bag: int, intervals: dict[int, dict[str, np.ndarray]], stats: AlignmentStats,
        entries: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    ) -> None:
        from dynadepth_core.imu.alignment import align_visual_inertial
        from dynadepth_core.imu.errors import ImuError

        ks = sorted(intervals)
        acc: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]] = {}
        frames = {k for k in ks} | {k + 1 for k in ks}
        stats.frames_total += len(frames)
        for win in self._windows(ks):
            stats.windows += 1
            iv = [intervals[k] for k in win]
            try:
                args, cov = _solver_inputs(iv)
                res = align_visual_inertial(*args, pose_cov=cov, min_condition=self.min_condition,
                                            reweight=self.reweight)
            except (ImuError, np.linalg.LinAlgError) as err:
                stats.skipped[f"solver error: {str(err)[:60]}"] += 1
                continue
            if not res.ok:
                # one counter per kind of reason (the numbers in it differ per window)
                stats.skipped[res.reason.split("(")[0].split(":")[0].strip()[:60] or "not ok"] += 1
                continue
            stats.good += 1
            stats.scales.append(float(res.scale))
            # gravity in each frame's axes: G_k = R_{c_k c_0} from the gyro chain
            R_cb = iv[0]["T_cb"][:3, :3]
            G = np.eye(3)
            for j, k in enumerate([*win, win[-1] + 1]):
                g_k = G @ res.g_c0
                cov_g = G @ res.cov_g_c0 @ G.T + 1e-4 * np.eye(3)
                acc.setdefault(k, []).append((res.v_ck[j], res.cov_v_ck[j], g_k, cov_g))
                if j < len(win):
                    R_k = R_cb @ iv[j]["dR"] @ R_cb.T  # R_{c_k c_k+1}
                    G = R_k.T @ G
        for k, items in acc.items():
            v, cov_v, g, cov_g = _fuse(items)
            if self.speed_sigma > 0:  # the level the IMU cannot see: an unknown scale of v along itself
                cov_v = cov_v + self.speed_sigma**2 * np.outer(v, v)
            entries[(bag, k)] = (v, cov_v, g, cov_g)
        stats.frames_covered += len(acc)

    def _windows(self, ks: list[int]) -> list[list[int]]:
        """Windows of ``window`` consecutive interval keys every ``stride`` (rejected intervals split a
        bag into runs; a run's tail gets a last window ending at its end)."""
        runs: list[list[int]] = []
        for k in ks:
            if runs and runs[-1][-1] == k - 1:
                runs[-1].append(k)
            else:
                runs.append([k])
        out: list[list[int]] = []
        for run in runs:
            starts = list(range(0, max(len(run) - self.window, 0) + 1, self.stride)) if len(run) >= 3 else []
            if starts and starts[-1] + self.window < len(run):
                starts.append(len(run) - self.window)
            out += [run[s0 : s0 + self.window] for s0 in starts]
        return out

    def _pooled_gains(self, per_bag: dict[int, dict[int, dict[str, np.ndarray]]]) -> tuple[np.ndarray, int]:
        """The pose net's per-axis gains pooled over every good window of every bag (module docstring)."""
        from dynadepth_core.imu.alignment import align_axis_scales, align_visual_inertial, pool_axis_gains
        from dynadepth_core.imu.errors import ImuError

        estimates = []
        for intervals in per_bag.values():
            for win in self._windows(sorted(intervals)):
                args, cov = _solver_inputs([intervals[k] for k in win])
                try:
                    iso = align_visual_inertial(*args, pose_cov=cov, min_condition=self.min_condition,
                                                reweight=self.reweight)
                    if not iso.ok:
                        continue
                    if iso.visual_noise_factors is not None:  # the noise the isotropic solve settled on
                        D = np.ones(6)
                        D[3:] = np.sqrt(iso.visual_noise_factors)
                        cov = cov * np.outer(D, D)
                    estimates.append(align_axis_scales(*args, start=iso, pose_cov=cov))
                except (ImuError, np.linalg.LinAlgError):
                    continue
        return pool_axis_gains(estimates)

    # ------------------------------------------------------------------ lookup
    def augment(self, batch: Sample) -> Sample:
        """``batch`` with both intervals' ``align`` priors (float64) looked up for its triplets.

        A triplet whose frame no good window covered gets ``valid`` False (and v = g = 0, identity
        covariances)."""
        n = batch.bag_index.shape[0]
        priors = []
        for col in (0, 1):  # the interval [k, k+1] starts at frame_index[:, col]
            v = torch.zeros(n, 3, dtype=torch.float64)
            g = torch.zeros(n, 3, dtype=torch.float64)
            cv = torch.eye(3, dtype=torch.float64).repeat(n, 1, 1)
            cg = torch.eye(3, dtype=torch.float64).repeat(n, 1, 1)
            ok = torch.zeros(n, dtype=torch.bool)
            for r in range(n):
                e = self.entries.get((int(batch.bag_index[r]), int(batch.frame_index[r, col])))
                if e is not None:
                    v[r], cv[r], g[r], cg[r] = (torch.from_numpy(x) for x in e)
                    ok[r] = True
            priors.append(VgPrior(v, g, cv, cg, ok))
        return dataclasses.replace(
            batch,
            prev=dataclasses.replace(batch.prev, align=priors[0]),
            next=dataclasses.replace(batch.next, align=priors[1]),
        )

    # ------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Plain tensors (``weights_only`` checkpoints)."""
        keys = sorted(self.entries)
        if not keys:
            return {"keys": torch.zeros(0, 2, dtype=torch.int64), "stats": self.stats.summary()}
        vals = [self.entries[k] for k in keys]
        return {
            "keys": torch.tensor(keys, dtype=torch.int64),
            "v": torch.from_numpy(np.stack([x[0] for x in vals])),
            "cov_v": torch.from_numpy(np.stack([x[1] for x in vals])),
            "g": torch.from_numpy(np.stack([x[2] for x in vals])),
            "cov_g": torch.from_numpy(np.stack([x[3] for x in vals])),
            "stats": self.stats.summary(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state_dict`."""
        keys = state["keys"].tolist()
        self.entries = {
            (int(b), int(k)): (state["v"][i].numpy(), state["cov_v"][i].numpy(), state["g"][i].numpy(),
                               state["cov_g"][i].numpy())
            for i, (b, k) in enumerate(keys)
        }


_Arrays7 = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _solver_inputs(iv: list[dict[str, np.ndarray]]) -> tuple[_Arrays7, np.ndarray]:
    """The positional arguments of ``imu.alignment``'s solvers for a window of refreshed intervals
    (rotations, translations, delta_R, alpha, beta, dt, T_cb) and the pose net's covariance."""
    from dynadepth_core.geometry.so3_np import so3_exp

    args: _Arrays7 = (
        np.stack([so3_exp(x["phi"]) for x in iv]), np.stack([x["p"] for x in iv]),
        np.stack([x["dR"] for x in iv]), np.stack([x["alpha"] for x in iv]),
        np.stack([x["beta"] for x in iv]), np.array([float(x["dt"]) for x in iv]), iv[0]["T_cb"],
    )
    return args, np.stack([x["cov"] for x in iv])


def _fuse(
    items: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Information-weighted mean of (v, cov_v, g, cov_g) estimates of one frame from several windows.

    Overlapping windows share data, so the fused covariance is not shrunk: it is the mean of the
    windows' covariances (conservative), while the mean is information-weighted."""
    out: list[np.ndarray] = []
    for xi, ci in ((0, 1), (2, 3)):
        infos = [np.linalg.inv(it[ci] + 1e-9 * np.eye(3)) for it in items]
        info = np.sum(infos, axis=0)
        mean = np.linalg.solve(info, np.sum([I @ it[xi] for I, it in zip(infos, items)], axis=0))
        out += [mean, np.mean([it[ci] for it in items], axis=0)]
    return out[0], out[1], out[2], out[3]
