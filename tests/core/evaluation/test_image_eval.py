"""`dynadepth eval --image`: KITTI 16-bit ground-truth PNGs, file/folder pairing, K from the KITTI
calibration, the protocol wired end to end (with a stand-in depth), and the sparse-depth drawing."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dynadepth_core.cli.main import main as cli_main
from dynadepth_core.evaluation import image_eval, plots
from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.gt import read_depth_png
from dynadepth_core.evaluation.image_eval import kitti_camera, pair_frames

H, W = 64, 212  # KITTI's aspect ratio (1242x375 / 5.86)
P_RECT_02 = "7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03"


def _write_depth_png(path: Path, depth_m: np.ndarray) -> None:
    """The benchmark's encoding: uint16 round(d * 256), 0 = none (NaN in depth_m)."""
    raw = np.where(np.isfinite(depth_m), np.round(np.nan_to_num(depth_m) * 256.0), 0).astype(np.uint16)
    assert cv2.imwrite(str(path), raw)


def _calib(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "calib_cam_to_cam.txt").write_text(f"S_rect_02: 1.242000e+03 3.750000e+02\nP_rect_02: {P_RECT_02}\n")
    return folder


def test_depth_png_reads_known_depths_exactly_in_metres(tmp_path: Path) -> None:
    raw = np.zeros((3, 4), dtype=np.uint16)
    raw[0, 0], raw[0, 1], raw[1, 2], raw[2, 3] = 256, 3200, 20479, 65535  # 1 m, 12.5 m, 79.99609375 m, max
    assert cv2.imwrite(str(tmp_path / "gt.png"), raw)
    depth = read_depth_png(tmp_path / "gt.png")
    assert depth.dtype == np.float32 and depth.shape == (3, 4)
    assert depth[0, 0] == 1.0 and depth[0, 1] == 12.5
    assert depth[1, 2] == np.float32(79.99609375) and depth[2, 3] == np.float32(65535 / 256)
    assert np.isnan(depth[raw == 0]).all() and np.isfinite(depth).sum() == 4  # 0 = no measurement


def test_depth_png_refuses_an_8_bit_visualisation(tmp_path: Path) -> None:
    assert cv2.imwrite(str(tmp_path / "vis.png"), np.full((4, 4, 3), 200, np.uint8))
    with pytest.raises(EvaluationError, match="not a KITTI depth PNG"):
        read_depth_png(tmp_path / "vis.png")
    with pytest.raises(EvaluationError, match="cannot read depth PNG"):
        read_depth_png(tmp_path / "missing.png")


def test_folders_are_paired_by_file_stem(tmp_path: Path) -> None:
    images, gts = tmp_path / "image_02", tmp_path / "groundtruth"
    images.mkdir()
    gts.mkdir()
    for stem in ("0000000001", "0000000002", "0000000003"):
        assert cv2.imwrite(str(images / f"{stem}.png"), np.zeros((4, 4, 3), np.uint8))
    for stem in ("0000000001", "0000000003"):
        _write_depth_png(gts / f"{stem}.png", np.ones((4, 4)))
    frames, skipped = pair_frames(images, gts)
    assert [f.name for f in frames] == ["0000000001", "0000000003"] and skipped == 1
    assert frames[1].gt_png == gts / "0000000003.png" and frames[1].velodyne is None
    (tmp_path / "empty").mkdir()
    with pytest.raises(EvaluationError, match="matched by file stem"):
        pair_frames(images, tmp_path / "empty")
    with pytest.raises(EvaluationError, match="is a file"):
        pair_frames(images, gts / "0000000001.png")
    with pytest.raises(EvaluationError, match="needs ground truth"):
        pair_frames(images)


def test_kitti_K_is_scaled_to_the_image_and_crops_are_refused(tmp_path: Path) -> None:
    calib = _calib(tmp_path / "calib")
    K, T_cam_velo = kitti_camera(calib, "02", 150, 497)  # the downscaled raw drive of shared/data/real
    assert K[0, 0] == pytest.approx(721.5377 * 497 / 1242) and K[1, 1] == pytest.approx(721.5377 * 150 / 375)
    # pixel centres map as cv2.resize maps them: c' = (c + 0.5) s - 0.5
    assert K[0, 2] == pytest.approx((609.5593 + 0.5) * 497 / 1242 - 0.5)
    assert K[1, 2] == pytest.approx((172.854 + 0.5) * 150 / 375 - 0.5)
    assert 0 < K[0, 2] < 497 and 0 < K[1, 2] < 150
    assert T_cam_velo is None  # no velodyne calibration in this folder
    with pytest.raises(EvaluationError, match="aspect ratio"):
        kitti_camera(calib, "02", 352, 1216)  # the depth-completion crop
    with pytest.raises(EvaluationError, match="P_rect_03"):
        kitti_camera(calib, "03", 375, 1242)


class _StandIn:
    """Replaces the estimator: ``factor`` x the ground truth planted by the test ("oracle": x 1)."""

    truth: np.ndarray = np.zeros((1, 1))
    factor = 1.0
    seen_K: list[np.ndarray] = []

    def __init__(self, checkpoint: str | None, device: str = "auto", options: Any = None) -> None:
        self.checkpoint = str(checkpoint)
        self.factor = 1.0 if checkpoint == "oracle" else _StandIn.factor
        self.inference_info = {"device": "cpu"}

    def depth(self, rgb: np.ndarray, K: np.ndarray) -> np.ndarray:
        _StandIn.seen_K.append(K)
        assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8
        return np.where(np.isfinite(_StandIn.truth), _StandIn.truth, 20.0).astype(np.float32) * self.factor


def test_eval_image_cli_scores_the_kitti_protocol(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(0)
    truth = np.full((H, W), np.nan)
    sparse = rng.random((H, W)) < 0.2
    truth[sparse] = rng.uniform(2.0, 90.0, sparse.sum())  # some beyond the 80 m cap: left out
    truth = (np.round(truth * 256) / 256).astype(np.float32)  # what the PNG can hold
    _write_depth_png(tmp_path / "gt.png", truth)
    cv2.imwrite(str(tmp_path / "img.png"), rng.integers(0, 255, (H, W), dtype=np.uint8))  # grey: 3 channels
    _StandIn.truth, _StandIn.factor = truth, 0.5  # half the distance: metric AbsRel 0.5, ratio 2
    monkeypatch.setattr(image_eval, "SingleImageDepth", _StandIn)
    out = tmp_path / "eval.json"
    args = ["eval", "--image", str(tmp_path / "img.png"), "--gt-png", str(tmp_path / "gt.png"),
            "--calib", str(_calib(tmp_path / "calib")), "--baseline-checkpoint", "oracle", "--json", str(out),
            "--report", str(tmp_path / "report")]
    assert cli_main(args) == 0
    summary = json.loads(out.read_text())
    depth = summary["depth"]
    assert summary["mode"] == "images" and summary["frames"] == 1 and depth["gt_kind"] == "png"
    assert depth["median_scaled"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert depth["metric"]["abs_rel"] == pytest.approx(0.5, abs=1e-6)
    assert depth["scale_ratio"]["mean"] == pytest.approx(2.0, abs=1e-6)
    base = summary["baseline"]["depth"]  # the second checkpoint, side by side
    assert base["metric"]["abs_rel"] == pytest.approx(0.0, abs=1e-6) and base["metric"]["a1"] == 1.0
    assert base["scale_ratio"]["mean"] == pytest.approx(1.0, abs=1e-6)
    # Garg crop and the 80 m cap: exactly the pixels the protocol keeps were scored
    from dynadepth_core.evaluation.metrics import evaluation_mask

    assert summary["per_image"][0]["valid_pixels"] == int(evaluation_mask(truth).sum())
    assert np.allclose(_StandIn.seen_K[-1], np.array(summary["K_image"]))
    assert summary["K_image"][0][0] == pytest.approx(721.5377 * W / 1242)
    assert all(block["rpe_trans_m"] is None and block["note"] for block in summary["ego_motion"].values())
    assert (tmp_path / "report" / "index.html").is_file() and (tmp_path / "report" / "depth_strip.png").is_file()


def test_eval_image_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["eval", "--image", str(tmp_path / "nope.png"), "--gt-png", "x.png", "--calib", "c"]) == 2
    assert "--image" in capsys.readouterr().err
    assert cli_main(["eval"]) == 2
    assert "either --bag BAG or --image" in capsys.readouterr().err
    assert cli_main(["eval", "--bag", "b", "--gt-png", "x.png"]) == 2
    assert "only work with --image" in capsys.readouterr().err


def test_sparse_ground_truth_is_drawn_dilated_with_the_nearest_depth() -> None:
    sparse = np.full((40, 60), np.nan, dtype=np.float32)
    sparse[10, 10], sparse[10, 11], sparse[30, 40] = 10.0, 4.0, 25.0
    shown = plots.display_depth(sparse)
    assert (~shown.mask).sum() == 3 * 4 + 3 * 3  # grown 3x3 (a small image): visible, not three single pixels
    assert shown[10, 10] == 10.0 and shown[10, 11] == 4.0  # measured points keep their value
    assert shown[9, 12] == 4.0 and shown[11, 9] == 10.0  # empty pixels take the nearest neighbour
    assert shown.mask[20, 20]  # far from any point: background
    dense = np.full((40, 60), 7.0, dtype=np.float32)
    dense[0, 0] = np.nan
    assert plots.display_depth(dense).mask.sum() == 1  # dense maps are not dilated
    png = plots.depth_strip([type("S", (), {"index": 0, "image": np.zeros((40, 60, 3), np.uint8),
                                            "pred": dense, "gt": sparse})()], 80.0)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
