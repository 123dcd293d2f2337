"""``estimator.mount_yaw``: the direction of travel's yaw in base_link, learned from the tracks' translations
(``nonholonomic_yaw_estimate``), alone and end to end on rendered drives of a car that is yawed off its
direction of travel (``dynadepth synth --side-slip``) and of one that is not."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dynadepth_core.estimator.config import WHEELED_VEHICLE, EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorConfigError
from dynadepth_core.estimator.mount_yaw import MountYaw


def _chord(step: float, turn: float, psi: float) -> np.ndarray:
    """base_link's translation over an interval of a constant-curvature arc turning by ``turn``, travelling
    ``psi`` to the left of base_link's x axis: the chord points half the turn (plus psi) ahead."""
    a = 0.5 * turn + psi
    return np.array([step * math.cos(a), step * math.sin(a), 0.0])


def test_a_constant_yaw_is_learned_and_its_sigma_is_honest() -> None:
    """Monte Carlo: 200 runs of 80 noisy intervals (1 m, 0.1 s, turning) of cars whose yaw off their x axis is
    drawn from the prior: the estimate's error over its own 1-sigma is standard normal (within sampling), and
    the 1-sigma is the prior's fused with the measurements. (A fixed yaw would show the prior's pull toward 0,
    the Bayesian estimate's shrinkage: -0.26 sigma at 0.4 deg.)"""
    rng = np.random.default_rng(3)
    sigma_lat = 0.03  # [m] sideways 1-sigma of one interval's translation
    z = []
    for _ in range(200):
        psi = 0.0087 * rng.standard_normal()
        est = MountYaw(prior_std=0.0087)
        for k in range(80):
            turn = 0.02 * math.sin(0.1 * k)
            t = _chord(1.0, turn, psi) + np.array([0.0, sigma_lat * rng.standard_normal(), 0.0])
            est.measure(t, np.diag([1e-4, sigma_lat**2, 1e-4]), turn, 0.1)
        assert est.rejected <= 2  # the 3-sigma gate drops ~0.3 % of honest draws
        z.append((est.yaw - psi) / est.std)
    expected_std = 1.0 / math.sqrt(1 / 0.0087**2 + (80 - est.rejected) / sigma_lat**2)
    assert est.std == pytest.approx(expected_std, rel=0.02)
    z_arr = np.array(z)
    assert abs(z_arr.mean()) < 0.25 and 0.8 < z_arr.std() < 1.2, (z_arr.mean(), z_arr.std())


def test_turning_alone_is_not_read_as_a_yaw() -> None:
    """The chord of a turning car points half the turn ahead; that is taken out, so a car on a 5 deg-per-frame
    curve with no yaw learns none (without the half-turn it would learn ~2.5 deg)."""
    est = MountYaw(prior_std=0.0087)
    for _ in range(50):
        turn = math.radians(5.0)
        est.measure(_chord(1.0, turn, 0.0), np.diag([1e-4, 1e-4, 1e-4]), turn, 0.1)
    assert abs(est.yaw) < 1e-9


def test_outliers_slow_reversing_and_broken_intervals_are_not_used() -> None:
    est = MountYaw(prior_std=0.0087)
    cov = np.diag([1e-4, 1e-4, 1e-4])
    for _ in range(20):
        assert est.measure(_chord(1.0, 0.0, 0.0), cov, 0.0, 0.1)
    before = (est.yaw, est.var)
    assert not est.measure(_chord(1.0, 0.0, math.radians(20.0)), cov, 0.0, 0.1)  # tracks pointing elsewhere
    assert est.rejected == 1
    assert not est.measure(_chord(0.05, 0.0, 0.01), cov, 0.0, 0.1)  # 0.5 m/s: below min_speed
    assert not est.measure(-_chord(1.0, 0.0, 0.0), cov, 0.0, 0.1)  # reversing
    assert not est.measure(np.array([np.nan, 0.0, 0.0]), cov, 0.0, 0.1)
    assert (est.yaw, est.var) == before and est.updates == 20


def test_the_walk_keeps_it_from_becoming_certain() -> None:
    """With a random walk the variance settles where the walk and the measurements balance; without one
    it shrinks like 1/N."""
    cov = np.diag([1e-4, 0.03**2, 1e-4])
    still, walking = MountYaw(0.0087), MountYaw(0.0087, walk=0.002)
    for _ in range(3000):
        for est in (still, walking):
            est.predict(0.1)
            est.measure(_chord(1.0, 0.0, 0.0), cov, 0.0, 0.1)
    steady = math.sqrt(math.sqrt(0.002**2 * 0.1 * 0.03**2))  # sqrt(q R) for q << R
    assert walking.std == pytest.approx(steady, rel=0.1)
    assert still.std < 0.2 * walking.std


def test_travel_rotation_takes_the_direction_of_travel_to_x() -> None:
    est = MountYaw(0.0087)
    est.yaw = math.radians(0.6)
    d = np.array([math.cos(est.yaw), math.sin(est.yaw), 0.0])
    np.testing.assert_allclose(est.travel_rotation() @ d, [1.0, 0.0, 0.0], atol=1e-12)


def test_bad_settings_say_what_to_change() -> None:
    with pytest.raises(ValueError, match="prior_std"):
        MountYaw(0.0)
    with pytest.raises(ValueError, match="walk"):
        MountYaw(0.01, walk=-1.0)
    with pytest.raises(EstimatorConfigError, match="nonholonomic_std"):
        EstimatorConfig(nonholonomic_yaw_estimate=True, nonholonomic_yaw_std=0.0087)
    with pytest.raises(EstimatorConfigError, match="visual_translation"):
        EstimatorConfig(**{**WHEELED_VEHICLE, "visual_translation": "pose_net"})
    with pytest.raises(EstimatorConfigError, match="nonholonomic_yaw_walk"):
        EstimatorConfig(nonholonomic_yaw_walk=-0.1)


def _drive(root: Path, seed: int, slip: bool) -> Path:
    out = root / f"car{seed}{'_slip' if slip else ''}"
    cmd = [sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--out", str(out), "--seed", str(seed),
           "--frames", "60", "--width", "320", "--height", "96", "--workers", "1"]
    subprocess.run(cmd + (["--side-slip"] if slip else []), check=True, capture_output=True, timeout=600)
    return out


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("mount_yaw")
    return {"slip": _drive(root, 101, True), "plain": _drive(root, 101, False)}


def _summary(bag: Path) -> dict:
    from dynadepth_core.evaluation.runner import EvalOptions, run_evaluation
    from dynadepth_core.evaluation.summary import summarize

    opts = {**WHEELED_VEHICLE, "precision": "fp32"}
    return summarize(run_evaluation(EvalOptions(bag=bag, device="cpu", progress=False, estimator_options=opts)))


def test_a_rendered_car_learns_its_yaw_off_the_direction_of_travel(drives: dict[str, Path],
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """With the shipped model's depth and the tracks: seed 101's slipping car travels ~0.60 deg to the right of
    its x axis over these 6 s (a 0.59 deg mounting yaw plus slow slip, ``SideSlipTrajectory``; the estimator
    never sees it), the same drive without slip 0. Measured 2026-12-25 here (320x96, 60 frames, 39 tracked
    intervals after the 2 s start): -0.23 deg learned with slip, +0.20 deg without, 1-sigma 0.27 deg; the
    learned yaw reads +0.12 to +0.27 deg on the plain 640x192 test drives (the tracks' direction has a bias of
    its own; docs/RESULTS.md, twenty-fifth session), hence the bounds; at 640x192 and 100 frames -0.49 and +0.13 deg."""
    from dynadepth_core.data.synthetic.trajectory import SideSlipTrajectory

    beta, _ = SideSlipTrajectory(None, 101).beta(np.linspace(0.0, 6.0, 61))
    true_psi = -math.degrees(float(beta.mean()))  # the body turned by +beta travels at -beta in its axes
    summary = _summary(drives["slip"])
    slip, plain = summary["estimator"]["mount_yaw"], _summary(drives["plain"])["estimator"]["mount_yaw"]
    for info in (slip, plain):
        assert info["updates"] >= 30 and info["std_deg"] < 0.6 * math.degrees(0.0087), info
    assert abs(slip["yaw_deg"] - true_psi) < 0.45, (slip, true_psi)
    assert abs(plain["yaw_deg"]) < 0.35, plain
    assert slip["yaw_deg"] - plain["yaw_deg"] < 0.4 * true_psi, (slip, plain, true_psi)
    from dynadepth_core.cli.eval import _print_summary

    _print_summary(summary)  # dynadepth eval prints it
    assert f"learned yaw of travel in base_link: {slip['yaw_deg']:+.3f}" in capsys.readouterr().out
