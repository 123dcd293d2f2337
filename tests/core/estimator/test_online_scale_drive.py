"""``online_scale: imu`` end to end: the estimator on a rendered drone drive (``dynadepth synth --motion
drone``) with the shipped model, through ``dynadepth eval``'s runner: the scale is measured from the IMU,
applied exactly to the published depth from the frame it is known, and it agrees with what the depth
needs against ground truth (which the estimator never sees)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="module")
def drone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # seed 8: its three 2 s windows are excited enough for two to pass with either shipped model (seed 7, used
    # until 2026-12-25, had one window at frame 50 with the 2026-12-18 model and none with the 2026-12-25 one)
    out = tmp_path_factory.mktemp("online_scale") / "drone8"
    subprocess.run([sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--out", str(out), "--seed", "8",
                    "--frames", "60", "--width", "320", "--height", "96", "--world", "randomized",
                    "--motion", "drone", "--workers", "1"], check=True, capture_output=True, timeout=600)
    return out


def _run(bag: Path, mode: str) -> tuple[object, dict]:
    from dynadepth_core.evaluation.runner import EvalOptions, run_evaluation
    from dynadepth_core.evaluation.summary import summarize

    run = run_evaluation(EvalOptions(bag=bag, device="cpu", progress=False,
                                     estimator_options={"online_scale": mode, "precision": "fp32"}))
    return run, summarize(run)


def test_the_imu_scale_is_applied_to_the_published_depth(drone: Path, tmp_path: Path) -> None:
    off_run, off = _run(drone, "off")
    on_run, on = _run(drone, "imu")
    assert off["estimator"]["online_scale"] is None and set(off_run.depth_scales) == {1.0}
    info = on["estimator"]["online_scale"]
    assert info["applied"] and info["windows_used"] >= 1, info
    first = info["first_applied_result"]
    # not before the 2 s start-up window at 10 Hz (its free-scale solve is the first window)
    assert first is not None and 18 <= first <= 50, info
    scales = np.array(on_run.depth_scales)
    assert (scales[:first] == 1.0).all() and (scales[first:] != 1.0).all()
    # the same depth net output, multiplied: each frame's median ratio gt / pred divides by its scale
    ratio_off, ratio_on = np.array(off_run.depth.ratios), np.array(on_run.depth.ratios)
    assert ratio_off.shape == ratio_on.shape == scales.shape
    np.testing.assert_allclose(ratio_on * scales, ratio_off, rtol=2e-3)
    # the IMU's scale is the one the net's depth needs against ground truth: the median over the frames of
    # median(gt) / median(pred) (the car-world net's ratio wanders 0.78-1.6 from frame to frame on a drone
    # drive, and its mean follows the worst frames); measured 1.162 against 1.222 on this drive with the
    # shipped model, 1.214 against 1.227 with the 2026-12-18 one (their means 1.358 and 1.350)
    need = float(np.median(ratio_off))
    assert abs(info["estimate"] / need - 1.0) < 0.08, (info, need)
    assert on["depth_online_scaled"]["images"] == len(scales) - first
    # the report draws it (the scale per scored image, in the ratios' order)
    from dynadepth_core.evaluation.report import write_report

    assert on_run.scored_depth_scales == list(scales)
    index = write_report(on_run, on, tmp_path / "report")  # type: ignore[arg-type]
    assert (tmp_path / "report" / "online_scale.png").stat().st_size > 1000
    assert "online_scale.png" in index.read_text()
