"""Real KITTI and EuRoC frames (../shared/data/real, read-only): the projected raw scan agrees with
the benchmark's own projection, the shipped model runs end to end on the real KITTI frame, and the
real-images figure is produced. Skipped with a reason where the shared data is absent (a user's clone)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from dynadepth_core.cli.main import main as cli_main
from dynadepth_core.evaluation.gt import read_depth_png
from dynadepth_core.evaluation.image_eval import kitti_camera
from dynadepth_core.evaluation.velodyne import project_velodyne, read_velodyne_bin

REAL = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "real"
KITTI = REAL / "kitti_frame_fullres"
needs_real = pytest.mark.skipif(
    not (KITTI / "depth_completion" / "groundtruth_image_02.png").is_file(),
    reason=f"real data not found at {REAL} (CI has shared/ beside the checkout; see shared/data/real/README.md)",
)
FAST = ["--backend", "eager", "--precision", "fp32", "--device", "cpu"]


@needs_real
def test_projected_scan_agrees_with_the_benchmarks_velodyne_png() -> None:
    K, T_cam_velo = kitti_camera(KITTI, "02", 375, 1242)
    assert T_cam_velo is not None
    ours = project_velodyne(read_velodyne_bin(KITTI / "lidar_data.bin"), T_cam_velo, K, 375, 1242)
    theirs = read_depth_png(KITTI / "depth_completion" / "velodyne_raw_image_02.png")
    assert abs(int(np.isfinite(ours).sum()) - int(np.isfinite(theirs).sum())) < 0.02 * np.isfinite(theirs).sum()
    # the benchmark rounds sub-pixel positions its own way: compare with the nearest of its 3x3 neighbours
    near = cv2.erode(np.where(np.isfinite(theirs), theirs, np.inf).astype(np.float32), np.ones((3, 3), np.uint8))
    both = np.isfinite(ours) & np.isfinite(near)
    rel = np.abs(ours[both] - near[both]) / near[both]
    assert both.sum() > 0.8 * np.isfinite(ours).sum() and np.mean(rel < 0.05) > 0.95


@needs_real
def test_shipped_model_on_the_real_kitti_frame(tmp_path: Path) -> None:
    out = tmp_path / "kitti.json"
    args = ["eval", "--image", str(KITTI / "sync_rect" / "cam_02.png"),
            "--gt-png", str(KITTI / "depth_completion" / "groundtruth_image_02.png"),
            "--velodyne", str(KITTI / "lidar_data.bin"), "--calib", str(KITTI), "--json", str(out), *FAST]
    assert cli_main(args) == 0
    summary = json.loads(out.read_text())
    png, scan = summary["depth_by_gt"]["png"], summary["depth_by_gt"]["velodyne"]
    assert summary["depth"] == png and summary["frames"] == 1
    assert summary["per_image"][0]["valid_pixels"] > 20_000  # the benchmark PNG is dense inside the crop
    assert summary["K_image"][0][2] == pytest.approx(609.5593)  # full resolution: P_rect_02 unchanged
    # a regression guard (the model of 2026-12-13: 0.186 median-scaled, scale 1.31; issue #14 targets 0.25 and
    # 0.85-1.15): a model that ignores the image or lost its metric scale fails here
    assert png["median_scaled"]["abs_rel"] < 0.30 and scan["median_scaled"]["abs_rel"] < 0.35
    assert 0.5 < png["scale_ratio"]["mean"] < 2.0


@needs_real
def test_real_images_figure(tmp_path: Path) -> None:
    from dynadepth_core.evaluation import real_report

    out, js = tmp_path / "real.png", tmp_path / "real.json"
    args = ["--out", str(out), "--data", str(REAL), "--checkpoint", "random", "--compare-checkpoint", "random",
            "--euroc-frames", "1", "--json", str(js), "--backend", "eager", "--precision", "fp32", "--device", "cpu"]
    assert real_report.main(args) == 0
    figure = cv2.imread(str(out))
    assert figure is not None and figure.shape[0] > 600  # KITTI rows + one EuRoC row
    summary = json.loads(js.read_text())
    assert set(summary["depth_by_gt"]) == {"png", "velodyne"} and "baseline" in summary
