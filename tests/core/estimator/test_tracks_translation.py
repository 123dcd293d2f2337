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
    translation error was 0.046 m, the tracks' 0.020 m (eleventh session); their error is the depth net's
    scale error, the pose net's its own."""
    net, _ = _vision_rpe(drive, "pose_net")
    tracks, _ = _vision_rpe(drive, "tracks")
    assert tracks < 0.6 * net, (tracks, net)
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
