"""The simulated GNSS velocity receiver: error model, bag round trip, speed interpolation (issue #18)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dynadepth_core.data.bag_index import read_streams
from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.dataset import BagDataset, gnss_speed_at
from dynadepth_core.data.synthetic.drive import write_bag
from dynadepth_core.data.synthetic.errors import SynthError
from dynadepth_core.data.synthetic.gnss import GnssModel, gnss_times, simulate_gnss_velocity

from .conftest import small_drive


def test_error_model_statistics_match_the_documented_densities() -> None:
    model = GnssModel(sigma_white_mps=0.05, sigma_bias_mps=0.03, bias_tau_s=60.0)
    t = gnss_times(model, 0.0, 2000.0)
    assert np.allclose(np.diff(t), 0.1) and abs(t[0] - model.stamp_offset_s) < 1e-9
    err = simulate_gnss_velocity(np.zeros((t.size, 3)), t, model, np.random.default_rng(0))
    # total std = sqrt(white^2 + bias^2), the variance written into the message covariance
    assert np.std(err) == pytest.approx(np.sqrt(model.variance), rel=0.25)
    # white part: first differences remove the slow bias, var(diff) ~ 2 sigma_white^2
    assert np.std(np.diff(err, axis=0)) == pytest.approx(np.sqrt(2) * 0.05, rel=0.05)
    with pytest.raises(SynthError, match="gnss-rate"):
        GnssModel(rate_hz=0.0).validate()


def test_synth_bag_round_trips_gnss_velocity(tmp_path: Path) -> None:
    drive = small_drive(frames=6)
    counts = write_bag(drive, tmp_path / "bag", progress=False)
    assert counts["/gnss/velocity"] >= 5
    with BagReader(tmp_path / "bag") as reader:
        assert reader.topics()["/gnss/velocity"][0] == "geometry_msgs/msg/TwistWithCovarianceStamped"
        st = read_streams(reader)
    stamps, v = drive.gnss()
    assert np.array_equal(st.gnss_stamps_ns, stamps) and np.allclose(st.gnss_v, v)
    assert np.allclose(st.gnss_var, GnssModel().variance)
    truth = drive.trajectory.state((stamps - drive.cfg.start_ns) * 1e-9).v_w
    assert np.max(np.abs(st.gnss_v - truth)) < 0.4  # a few sigma of the 0.058 m/s error
    ds = BagDataset(tmp_path / "bag", 48, 160, with_gt=True)
    sample = ds[1]
    true_speed = float(sample.gt.v_ck.norm())
    assert abs(float(sample.gnss.speed[1]) - true_speed) < 0.3
    assert float(sample.gnss.var[1]) == pytest.approx(GnssModel().variance, rel=1e-5)
    assert ds.bags_without_gnss == []


def test_bag_without_gnss_is_reported(tmp_path: Path) -> None:
    drive = small_drive(frames=4, gnss=None)
    counts = write_bag(drive, tmp_path / "bag", progress=False)
    assert "/gnss/velocity" not in counts
    ds = BagDataset(tmp_path / "bag", 48, 160, with_gt=False)
    assert ds.bags_without_gnss == [str(tmp_path / "bag")]
    assert np.isnan(ds[1].gnss.speed.numpy()).all()


def test_speed_interpolation_by_hand() -> None:
    stamps = np.array([0, 100_000_000, 200_000_000, 1_000_000_000], dtype=np.int64)
    v = np.array([[3.0, 4.0, 0.0], [6.0, 8.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 1.0]])
    var = np.array([[0.01, 0.04, 1.0]] * 4)
    speed, svar = gnss_speed_at(stamps, v, var, np.array([50_000_000, 100_000_000, 600_000_000, -1]))
    assert speed[0] == pytest.approx(7.5) and speed[1] == pytest.approx(10.0)
    # variance along the direction (0.6, 0.8, 0): 0.36 * 0.01 + 0.64 * 0.04
    assert svar[0] == pytest.approx(0.36 * 0.01 + 0.64 * 0.04)
    assert np.isnan(speed[2]) and np.isnan(speed[3])  # an 0.8 s gap; before the first epoch
