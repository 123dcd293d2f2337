"""benchmarks.train_velocity_sources: each row's config is the base config with only its method keys and
the budget changed (valid, loadable), and the table reads the eval JSONs it is given."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from benchmarks.train_velocity_sources import VARIANTS, table, variant_config, write_markdown
from dynadepth_core.training.config import load_config

REPO = Path(__file__).resolve().parents[2]


def test_each_row_changes_only_its_method_keys_and_the_budget(tmp_path: Path) -> None:
    base_path = REPO / "config" / "train_cpu.yaml"
    base = yaml.safe_load(base_path.read_text())
    for name in VARIANTS:
        path = variant_config(base_path, REPO / "config" / "train_cpu_imu.yaml", name, 123, tmp_path)
        cfg = load_config(path)  # a valid training config
        assert cfg.optim.max_steps == 123
        raw = yaml.safe_load(path.read_text())
        for section in ("model", "loss", "ekf", "run"):
            assert raw[section] == base[section], (name, section)
        if name == "imu":  # the imu config's alignment keys
            imu = yaml.safe_load((REPO / "config" / "train_cpu_imu.yaml").read_text())["method"]
            assert cfg.method.velocity_source == "imu" and cfg.method.align_start == imu["align_start"]
            assert cfg.method.align_gyro_fallback == imu["align_gyro_fallback"]
        if name == "constant_velocity":
            assert not cfg.method.imu_accel and cfg.method.velocity_source == "gnss"
        if name == "oracle":
            assert cfg.method.velocity_source == "oracle"
        if name == "vision_only":
            assert not (cfg.method.imu_photo or cfg.method.consistency or cfg.method.use_ekf)
        if name in ("gnss", "imu", "oracle"):
            assert cfg.method.imu_accel


def test_table_averages_the_eval_jsons_and_marks_missing_rows(tmp_path: Path) -> None:
    (tmp_path / "json").mkdir()
    for seed, (rel, scale) in zip((100, 101), ((0.10, 0.98), (0.20, 1.02))):
        doc = {"depth": {"metric": {"abs_rel": rel}, "median_scaled": {"abs_rel": rel / 2},
                         "scale_ratio": {"mean": scale, "std": 0.05}},
               "ego_motion": {"fused": {"rpe_trans_m": 0.1, "nees": 6.0, "gt_step_m": 1.0},
                              "vision": {"rpe_trans_m": 0.2}, "pose_net": {"rpe_trans_m": 0.4}}}
        (tmp_path / "json" / f"src_gnss_default_s{seed}.json").write_text(json.dumps(doc))
    runs = {"gnss": tmp_path / "runs" / "gnss", "oracle": tmp_path / "runs" / "oracle"}
    runs["gnss"].mkdir(parents=True)
    # the training EKF's gain: the mean over the last 10 % of the logged rows (rows 19-20 of 20 here)
    rows = "\n".join(f"{10 * k},{0.5 if k > 18 else 0.1}" for k in range(1, 21))
    (runs["gnss"] / "metrics.csv").write_text("step,ekf_gain_trans\n" + rows + "\n")
    result = table(["gnss", "oracle"], runs, tmp_path, [100, 101], 50)
    row = result["rows"]["gnss"]
    assert row["metric_abs_rel"] == [0.10, 0.20] and result["rows"]["oracle"] is None
    assert row["pose_net_rpe_m"] == [0.4, 0.4] and row["ekf_gain_trans"] == 0.5
    text = write_markdown(result, tmp_path / "sources.md", "cmd")
    assert "| gnss | 0.150 (0.100 / 0.200) | 1.000 ± 0.050 |" in text
    assert "| 0.200 (0.200 / 0.200) | 0.400 (0.400 / 0.400) | 6.0 (6.0 / 6.0) | 0.5000 |" in text
    assert "| oracle | – |" in text
