"""`dynadepth ablate` orchestration with a stand-in command runner: configs, resumability, tables."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from dynadepth_core.evaluation.ablation import AblationOptions, run_ablation, select_variants
from dynadepth_core.evaluation.errors import EvaluationError


class FakeRunner:
    """Pretends to run synth/train/eval: creates their outputs and records the commands."""

    def __init__(self) -> None:
        self.calls: list[list[str]] = []

    def __call__(self, argv: list[str], log: Path) -> None:
        self.calls.append(argv)
        sub = argv[argv.index("dynadepth_core") + 1]
        out = Path(argv[argv.index("--out") + 1]) if "--out" in argv else None
        if sub == "synth":
            assert out is not None
            out.mkdir(parents=True)
            (out / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
        elif sub == "train":
            assert out is not None
            out.mkdir(parents=True, exist_ok=True)
            (out / "model.pt").write_bytes(b"weights")
            (out / "run.json").write_text("{}")
            (out / "cfg.yaml").write_text(Path(argv[argv.index("--config") + 1]).read_text())
        elif sub == "eval":
            cfg = yaml.safe_load(Path(argv[argv.index("--checkpoint") + 1]).parent.joinpath("cfg.yaml").read_text())
            ratio = 1.0 if cfg["method"]["imu_photo"] else 25.0
            metrics = {k: 0.1 for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")}
            data = {"frames": 5, "depth": {"median_scaled": metrics, "metric": {**metrics, "abs_rel": 0.2},
                                           "scale_ratio": {"mean": ratio, "std": 0.05}}}
            Path(argv[argv.index("--json") + 1]).parent.mkdir(parents=True, exist_ok=True)
            Path(argv[argv.index("--json") + 1]).write_text(json.dumps(data))


@pytest.fixture
def base_config(tmp_path: Path) -> Path:
    path = tmp_path / "base.yaml"
    path.write_text("model:\n  preset: cpu\nmethod:\n  use_ekf: true\n  velocity_source: oracle\n"
                    "optim:\n  lr: 1.0e-4\n")
    return path


def test_ablation_writes_configs_tables_and_resumes(tmp_path: Path, base_config: Path) -> None:
    opts = AblationOptions(out_dir=tmp_path / "abl", config=base_config, steps=7, tables=("3", "4"),
                           variants=("t3_full", "t3_vision_only", "t4_mo_ekf_novg"), synth_train_seeds=(1,))
    runner = FakeRunner()
    results = run_ablation(opts, run=runner)
    kinds = [argv[argv.index("dynadepth_core") + 1] for argv in runner.calls]
    # clean + moving-objects training drives and the test drive, then train + eval per variant
    assert kinds == ["synth", "synth", "synth"] + ["train", "eval"] * 3
    synth_mo = next(a for a in runner.calls if a[3] == "synth" and "--degrade" in a)
    assert synth_mo[synth_mo.index("--degrade") + 1] == "moving-objects"
    eval_mo = next(a for a in runner.calls if a[3] == "eval" and "t4_mo_ekf_novg" in " ".join(a))
    assert eval_mo[eval_mo.index("--degrade") + 1] == "moving-objects"
    full = yaml.safe_load((tmp_path / "abl" / "configs" / "t3_full.yaml").read_text())
    assert full["method"] == {"use_ekf": True, "velocity_source": "gnss", "imu_photo": True, "consistency": True,
                              "vg": True, "gnss_velocity": "vehicle"}
    assert full["optim"] == {"lr": 1e-4, "max_steps": 7} and full["model"] == {"preset": "cpu"}
    vision = yaml.safe_load((tmp_path / "abl" / "configs" / "t3_vision_only.yaml").read_text())
    assert not any(vision["method"][k] for k in ("use_ekf", "imu_photo", "consistency", "vg"))
    assert results["t3_vision_only"]["depth"]["scale_ratio"]["mean"] == 25.0
    table = (tmp_path / "abl" / "ablation.md").read_text()
    assert "## Table 3" in table and "## Table 4" in table
    assert "| t3_full | clean | ✓ | ✓ | ✓ | ✓ | 1.000 ± 0.050 | 0.100 |" in table
    assert "| t3_vision_only | clean |  |  |  |  | 25.000 ± 0.050 |" in table
    assert "| t4_mo_ekf_novg | MO | ✓ | ✓ | ✓ |  |" in table
    summary = json.loads((tmp_path / "abl" / "ablation.json").read_text())
    assert summary["variants"]["t3_full"]["result"]["frames"] == 5
    # a second run finds everything done and runs nothing
    again = FakeRunner()
    run_ablation(opts, run=again)
    assert again.calls == []


def test_interrupted_training_is_resumed(tmp_path: Path, base_config: Path) -> None:
    opts = AblationOptions(out_dir=tmp_path / "abl", config=base_config, steps=3, variants=("t3_ekf_imu",),
                           synth_train_seeds=(1,))
    (tmp_path / "abl" / "runs" / "t3_ekf_imu" / "checkpoints").mkdir(parents=True)
    (tmp_path / "abl" / "runs" / "t3_ekf_imu" / "checkpoints" / "last.pt").write_bytes(b"partial")
    runner = FakeRunner()
    run_ablation(opts, run=runner)
    train = next(a for a in runner.calls if a[3] == "train")
    assert "--resume" in train and train[train.index("--max-steps") + 1] == "3"


def test_variant_selection_errors() -> None:
    assert len(select_variants(("3",))) == 7 and len(select_variants(("4",))) == 8
    with pytest.raises(EvaluationError, match="unknown ablation variant"):
        select_variants(("3",), ("t9_magic",))
    with pytest.raises(EvaluationError, match="Table 3 and Table 4"):
        select_variants(("5",))


def test_subprocess_runner_logs_and_names_the_failure(tmp_path: Path) -> None:
    import sys

    from dynadepth_core.evaluation.ablation import subprocess_runner

    log = tmp_path / "logs" / "x.log"
    subprocess_runner([sys.executable, "-c", "print('hello')"], log)
    assert "hello" in log.read_text()
    with pytest.raises(EvaluationError, match=r"exit status 3: .* \(see .*x\.log\)"):
        subprocess_runner([sys.executable, "-c", "raise SystemExit(3)"], log)


def test_cli_lists_variants(capsys: pytest.CaptureFixture[str]) -> None:
    from dynadepth_core.cli.main import main

    assert main(["ablate", "--out", "unused", "--tables", "4", "--list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 8 and out[0].startswith("t4_ic_vision_only")
