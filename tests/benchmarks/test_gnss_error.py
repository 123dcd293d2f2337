"""benchmarks.gnss_error: the per-drive GNSS speed error of a synthetic bag (white noise + one bias draw)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.gnss_error import main, speed_error


def test_speed_error_of_a_synth_drive(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "drive"
    subprocess.run([sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--out", str(bag), "--seed", "5",
                    "--frames", "30", "--width", "128", "--height", "64", "--workers", "1", "--supersample", "1"],
                   check=True, capture_output=True, timeout=600)
    e = speed_error(bag)
    assert e.size >= 25 and np.isfinite(e).all()
    # synth's model: white 0.05 m/s per axis plus a 0.03 m/s bias, nearly constant over 3 s
    assert 0.02 < float(e.std()) < 0.1 and abs(float(e.mean())) < 0.15
    assert main([str(bag)]) == 0
    assert "sigma_bias" in capsys.readouterr().out
