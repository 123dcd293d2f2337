"""benchmarks.oxts_lateral on the real KITTI drive: a real car's sideways velocity is not zero."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.oxts_lateral import drive_stats, main
from tests.real_data import real_folder


def test_real_kitti_drive_side_velocity_and_printout(capsys: pytest.CaptureFixture[str]) -> None:
    drive = real_folder("kitti_raw_downscaled") / "2011_09_26" / "2011_09_26_drive_0001_sync"
    s = drive_stats(drive)
    assert s["records"] == 108
    assert 5.0 < s["speed_mean"] < 15.0
    # the roof unit's sideways velocity: a few cm/s, far above its 0.01 m/s accuracy
    assert 0.02 < s["vl_rms"] < 0.3 and s["vl_rms"] > 3 * s["vel_accuracy_mean"]
    assert s["vl_rms"] == pytest.approx(np.hypot(s["vl_mean"], s["vl_std"]), rel=1e-9)
    assert main([str(drive)]) == 0
    assert "2011_09_26_drive_0001_sync | 108 |" in capsys.readouterr().out


def test_a_folder_without_oxts_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(SystemExit, match="no readable OXTS records"):
        drive_stats(tmp_path)
