"""The evaluation pass over a toy bag: plumbing checked with an oracle estimator, then the real one."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from dynadepth_core.cli.main import main
from dynadepth_core.data.toy_bag import write_toy_bag
from dynadepth_core.evaluation import runner as runner_mod
from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.metrics import DEPTH_KEYS
from dynadepth_core.evaluation.runner import EvalOptions, run_evaluation
from dynadepth_core.evaluation.summary import summarize
from dynadepth_core.nets import build_model, preset_config
from dynadepth_core.training.checkpoint import save_checkpoint
from tests.core.evaluation.oracle import SPEC, OracleEstimator


@pytest.fixture(scope="module")
def toy_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_toy_bag(tmp_path_factory.mktemp("eval") / "toy", SPEC)


def test_oracle_estimator_scores_perfectly(toy_bag: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner_mod, "_make_estimator", lambda options, ctx: OracleEstimator())
    run = run_evaluation(EvalOptions(bag=toy_bag, progress=False, crop="none"))
    summary = summarize(run)
    assert summary["frames"] == SPEC.frames
    assert summary["depth"]["images"] == SPEC.frames
    assert summary["depth"]["metric"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert summary["depth"]["scale_ratio"]["mean"] == pytest.approx(1.0, abs=1e-6)
    fused, vision, imu = (summary["ego_motion"][s] for s in ("fused", "vision", "imu"))
    assert fused["intervals"] == SPEC.frames - 1
    # perfect fused motion: no odometry position error against the (growing) published covariance
    odo = summary["odometry_covariance"]
    assert odo["frames"] == SPEC.frames - 1 and odo["final_error_m"] < 1e-3 and odo["position_nees_mean"] < 1e-3
    assert fused["drift_ate_pct"] == pytest.approx(0.0, abs=0.05) and fused["path_length_m"] > 0
    # the odometry is interpolated linearly between 100 Hz poses on a circle: errors of ~1e-5 m remain
    assert fused["rpe_trans_m"] == pytest.approx(0.0, abs=1e-4)
    assert fused["rpe_rot_deg"] == pytest.approx(0.0, abs=1e-4)
    assert fused["ate_m"] == pytest.approx(0.0, abs=1e-4)
    assert vision["rpe_trans_m"] == pytest.approx(0.1, abs=1e-4)
    assert vision["ate_unaligned_m"] > 0.1
    # translation errors of 0.1 m against sigma 0.1 m: NEES = 1 per interval
    assert vision["nees"] == pytest.approx(1.0, abs=1e-2)
    # the planted +0.1 m on x is all systematic: the mean error per camera axis, in % of the mean step
    assert vision["trans_bias_pct"] == pytest.approx([10.0 / vision["gt_step_m"], 0.0, 0.0], abs=1e-2)
    assert fused["trans_bias_pct"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-2)
    assert imu["intervals"] == SPEC.frames - 2 and imu["bridged_intervals"] == 1
    assert imu["nees"] is None and "no covariance" in imu["note"]


def test_oracle_twice_too_far(toy_bag: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner_mod, "_make_estimator", lambda options, ctx: OracleEstimator(scale=2.0))
    summary = summarize(run_evaluation(EvalOptions(bag=toy_bag, progress=False, crop="none", max_depth=200.0)))
    assert summary["depth"]["scale_ratio"]["mean"] == pytest.approx(0.5, abs=1e-6)
    assert summary["depth"]["median_scaled"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)


def test_bad_options_are_named(toy_bag: Path) -> None:
    with pytest.raises(EvaluationError, match="--max-frames 1"):
        run_evaluation(EvalOptions(bag=toy_bag, max_frames=1))
    with pytest.raises(EvaluationError, match="--gt-topic /nope is not in the bag"):
        run_evaluation(EvalOptions(bag=toy_bag, gt_topic="/nope", checkpoint="random", progress=False))


def _contract_keys(data: dict[str, Any]) -> None:
    assert isinstance(data["frames"], int)
    for mode in ("median_scaled", "metric"):
        assert set(DEPTH_KEYS) <= set(data["depth"][mode])
        assert all(isinstance(data["depth"][mode][k], float) for k in DEPTH_KEYS)
    assert {"mean", "std"} <= set(data["depth"]["scale_ratio"])
    for source in ("fused", "vision", "imu", "filter_prior"):
        assert {"rpe_trans_m", "rpe_rot_deg", "ate_m", "nees"} <= set(data["ego_motion"][source])
    for source in ("fused", "vision"):
        assert isinstance(data["ego_motion"][source]["rpe_trans_m"], float)
    assert isinstance(data["ego_motion"]["fused"]["nees"], float)
    # the toy bag is shorter than the 1 s the alignment needs: no IMU-only row, and it says why
    imu = data["ego_motion"]["imu"]
    assert imu["rpe_trans_m"] is None and "no imu motion" in imu["note"]


def test_cli_eval_json_and_report(toy_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from PIL import Image

    out_json, report = tmp_path / "out" / "eval.json", tmp_path / "report"
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "metrics.csv").write_text(
        "step,loss,ego_var_rot,ego_var_trans,val_abs_rel\n0,1.0,1e-3,0.3,0.5\n100,0.8,5e-4,0.2,\n200,0.6,2e-4,0.1,0.2\n"
    )
    baseline = tmp_path / "baseline.pt"
    torch.manual_seed(0)
    save_checkpoint(baseline, build_model(preset_config("cpu", height=64, width=128)), meta={"note": "test"})
    code = main([
        "eval", "--bag", str(toy_bag), "--checkpoint", "random", "--random-preset", "cpu", "--input-size", "64", "128",
        "--json", str(out_json), "--report", str(report), "--run-dir", str(run_dir), "--crop", "none",
        "--degrade", "moving-objects", "--baseline-checkpoint", str(baseline), "--samples", "2", "--no-progress",
        "--precision", "fp32", "--backend", "eager",
    ])
    assert code == 0
    data = json.loads(out_json.read_text())
    _contract_keys(data)
    assert data["frames"] == SPEC.frames and data["degrade"] == "moving-objects"
    assert (data["inference"]["precision"], data["inference"]["backend"]) == ("fp32", "eager")  # --precision, --backend
    assert data["baseline"]["depth"]["images"] == SPEC.frames
    assert data["baseline"]["depth"]["scale_ratio"]["mean"] > 0
    assert "scale ratio" in capsys.readouterr().out
    html = (report / "index.html").read_text()
    assert "data:image/png;base64," in html and "AbsRel" in html
    names = ["depth_strip.png", "scale_ratio_hist.png", "trajectory_topview.png", "translation_uncertainty.png",
             "training_curves.png"]
    for name in names:
        img = np.asarray(Image.open(report / name).convert("RGB"))
        assert img.shape[0] >= 200 and img.shape[1] >= 300, name
        assert img.std() > 5.0, name  # not a blank canvas
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20, name
    assert json.loads((report / "eval.json").read_text())["frames"] == SPEC.frames


def test_cli_reports_a_missing_bag_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "--bag", str(tmp_path / "none"), "--checkpoint", "random"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0]


def test_bag_without_ground_truth_keeps_the_contract_keys(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import replace

    bag = write_toy_bag(tmp_path / "nogt", replace(SPEC, frames=3, with_gt=False))
    monkeypatch.setattr(runner_mod, "_make_estimator", lambda options, ctx: OracleEstimator())
    run = run_evaluation(EvalOptions(bag=bag, progress=False))
    summary = summarize(run)
    assert summary["frames"] == 3 and summary["depth"]["metric"]["abs_rel"] is None
    assert "no ground-truth depth" in summary["depth"]["note"]
    fused = summary["ego_motion"]["fused"]
    assert fused["rpe_trans_m"] is None and "odometry" in fused["note"]
    assert any("ego-motion is not scored" in w for w in summary["warnings"])
    assert run.samples and run.samples[0].pred is not None and run.samples[0].gt is None
    json.dumps(summary, allow_nan=False)


def test_cli_estimator_config_is_applied_and_a_bad_one_is_one_line(
    toy_bag: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    seen: list[dict[str, Any]] = []

    def record(options: EvalOptions, ctx: Any) -> OracleEstimator:
        seen.append(dict(options.estimator_options))
        return OracleEstimator()

    monkeypatch.setattr(runner_mod, "_make_estimator", record)
    cfg = tmp_path / "est.yaml"
    cfg.write_text("p0_vel_var: 1.0\nimu_noise: {accel_noise: 0.6}\nprecision: bf16\n")
    code = main(["eval", "--bag", str(toy_bag), "--estimator-config", str(cfg), "--precision", "fp32",
                 "--crop", "none", "--no-progress"])
    assert code == 0
    # the YAML is passed on; --precision overrides its precision
    assert seen == [{"p0_vel_var": 1.0, "imu_noise": {"accel_noise": 0.6}, "precision": "fp32"}]
    capsys.readouterr()
    cfg.write_text("- not a mapping\n")
    assert main(["eval", "--bag", str(toy_bag), "--estimator-config", str(cfg), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "must hold a mapping of EstimatorConfig fields" in err[0]


def test_the_filter_and_the_dead_reckoning_are_compared_on_the_same_intervals() -> None:
    """The IMU-only row starts at the alignment; the filter's row also holds the vision-only intervals
    published before it. ``ego_motion_common`` compares them where both exist."""
    from dynadepth_core.evaluation.pose_metrics import rpe
    from dynadepth_core.evaluation.summary import MotionArrays, common_interval_rpe

    n, first = 10, 3
    T_gt = np.tile(np.eye(4), (n, 1, 1))
    T_gt[:, 2, 3] = 1.0  # 1 m forward per interval

    def moved(dx: np.ndarray) -> np.ndarray:
        T = T_gt.copy()
        T[:, 0, 3] += dx
        return T

    fused = moved(np.r_[np.full(first, 0.3), np.zeros(n - first)])  # vision only before the alignment
    imu = moved(np.full(n, 0.05))
    imu[:first] = np.nan  # dead reckoning starts at the alignment
    arrays = MotionArrays(T_gt=T_gt, est={"fused": fused, "vision": moved(np.full(n, 0.1)),
                                          "pose_net": moved(np.full(n, 0.2)), "imu": imu})
    block = common_interval_rpe(arrays)
    assert block is not None and block["intervals"] == n - first and block["of"] == n
    assert block["fused"]["rpe_trans_m"] == pytest.approx(0.0, abs=1e-12)
    assert block["imu"]["rpe_trans_m"] == pytest.approx(0.05)
    assert block["vision"]["rpe_trans_m"] == pytest.approx(0.1)
    # over its own intervals the filter's row reads worse than the dead reckoning's (0.09 > 0.05)
    assert rpe(T_gt, fused)["rpe_trans_m"] == pytest.approx(0.3 * first / n)
    arrays.est["imu"] = np.full((n, 4, 4), np.nan)
    assert common_interval_rpe(arrays) is None
