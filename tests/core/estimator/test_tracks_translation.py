"""``estimator.visual_translation: tracks``: the visual measurement's translation from Lucas-Kanade tracks
lifted with the predicted depth and rotated by the gyro (issue #15's second visual measurement), run
through ``dynadepth eval`` with the shipped model on a rendered drive."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dynadepth_core.estimator import EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorConfigError


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tracks") / "s100"
    subprocess.run([sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--out", str(out), "--seed", "100",
                    "--frames", "20", "--width", "640", "--height", "192", "--workers", "1"],
                   check=True, capture_output=True, timeout=600)
    return out


def _vision_rpe(bag: Path, translation: str) -> tuple[float, dict]:
    from dynadepth_core.evaluation.runner import EvalOptions, run_evaluation
    from dynadepth_core.evaluation.summary import summarize

    run = run_evaluation(EvalOptions(bag=bag, device="cpu", progress=False,
                                     estimator_options={"visual_translation": translation, "precision": "fp32"}))
    return float(summarize(run)["ego_motion"]["vision"]["rpe_trans_m"]), run


def test_tracks_measure_the_translation_better_than_the_pose_net(drive: Path) -> None:
    """On a 640x192 drive of the shipped model's own world (steps of ~1 m) the pose net's per-frame
    translation error is 0.046 m, the tracks' 0.034 m; their error is the depth net's scale error, the
    pose net's its own. (0.020 m with the eleventh session's 15 px window, whose 1-2 % short steps
    happened to cancel this drive's depth, ~3 % too far over these 20 frames; over the whole 100-frame
    drive the tracks are 3.7 % of the step against the net's 17.1 %, RESULTS.md.)"""
    net, _ = _vision_rpe(drive, "pose_net")
    tracks, _ = _vision_rpe(drive, "tracks")
    assert tracks < 0.85 * net, (tracks, net)
    assert tracks < 0.04, tracks


def test_visual_translation_is_validated() -> None:
    assert EstimatorConfig(visual_translation="tracks").visual_translation == "tracks"
    with pytest.raises(EstimatorConfigError, match="visual_translation"):
        EstimatorConfig(visual_translation="flow")


def test_the_nets_scale_consider_term_does_not_apply_to_a_tracks_translation() -> None:
    from dynadepth_core.estimator import Estimator

    est = Estimator(EstimatorConfig(checkpoint="random", pose_scale_std=0.2, pose_var_scale=[4, 4, 4, 9, 9, 9]))
    cov = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 4e-4])
    t = np.array([0.0, 0.0, 1.0])
    net = est._measurement_cov(cov, t, adapt=False)
    np.testing.assert_allclose(np.diag(net)[3:], [9e-4, 9e-4, 9 * 4e-4 + 0.04])
    est._translation_from_tracks = True
    tracks = est._measurement_cov(cov, t, adapt=False)
    np.testing.assert_allclose(tracks[3:, 3:], cov[3:, 3:])  # the tracks' own covariance
    np.testing.assert_allclose(np.diag(tracks)[:3], 4e-6)  # the rotation is still the net's, calibrated


def test_with_the_true_depth_the_tracks_translation_has_no_scale_bias(drive: Path) -> None:
    """The tracker itself, apart from the depth net: the true depth and rotation, the network's 320x96.
    A 15 px Lucas-Kanade window made the rendered car drives' steps 1.2-2.6 % short (2.1 % on this one);
    the 7 px window of ``TrackOptions`` is within -0.8..+0.6 % on the validation and test drives
    (``python -m benchmarks.tracks_bias``, twelfth and thirteenth sessions)."""
    import cv2

    from benchmarks.tracks_bias import bag_frames
    from dynadepth_core.geometry.tracks import TrackOptions, pair_translation
    from dynadepth_core.geometry.undistort import scale_intrinsic_rows

    _, run = _vision_rpe(drive, "tracks")  # for its ground-truth camera trajectory
    images, depths, K = bag_frames(drive)
    stamps = sorted(images)
    T_w_c, valid = run.gt_trajectory.camera_poses(stamps)
    assert valid.all()
    h0, w0 = next(iter(images.values())).shape[:2]
    w, h = 320, 96
    Ks = scale_intrinsic_rows(K, w / w0, h / h0)  # the K of the resized images, as the estimator's
    ratios = []
    for i in range(len(stamps) - 1):
        t0, t1 = stamps[i], stamps[i + 1]
        T = np.linalg.inv(T_w_c[i]) @ T_w_c[i + 1]  # T_{c_prev c_frame}
        a = cv2.resize(images[t0], (w, h), interpolation=cv2.INTER_AREA)
        b = cv2.resize(images[t1], (w, h), interpolation=cv2.INTER_AREA)
        depth = cv2.resize(depths[t1], (w, h), interpolation=cv2.INTER_NEAREST)
        est = pair_translation(a, b, depth, Ks, T[:3, :3], "b", None, TrackOptions())
        assert est is not None
        ratios.append(est.t @ T[:3, 3] / (T[:3, 3] @ T[:3, 3]))
    assert len(ratios) >= 15
    assert abs(float(np.mean(ratios)) - 1.0) < 0.01, np.mean(ratios)
