"""The estimator intake undistorts frames of a distorted calibration and queues them with the pinhole K."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from dynadepth_core.estimator.config import EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorInputError
from dynadepth_core.estimator.intake import StreamIntake
from dynadepth_core.estimator.types import EstimatorStats
from dynadepth_core.geometry.undistort import Undistorter, calibration_from_arrays, pinhole_K

K = np.array([[200.0, 0.0, 95.5], [0.0, 200.0, 63.5], [0.0, 0.0, 1.0]])


def _intake() -> StreamIntake:
    return StreamIntake(EstimatorConfig(), EstimatorStats(), threading.Lock())


def test_distorted_frame_is_undistorted_once_per_calibration() -> None:
    intake = _intake()
    calib = calibration_from_arrays(K, 192, 128, "plumb_bob", [-0.3, 0.1, 0.001, 0.0, 0.0])
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (128, 192, 3), dtype=np.uint8) for _ in range(3)]
    for i, img in enumerate(images):
        intake.push_image(1_000 + i, img, calib)
    frames = intake.take_all()
    assert len(frames) == 3 and intake.undistorter.maps_built == 1
    expected, K_pin = Undistorter()(images[1], calib)
    np.testing.assert_array_equal(frames[1].image, expected)
    np.testing.assert_allclose(frames[1].K, K_pin)
    np.testing.assert_allclose(frames[1].K, pinhole_K(calib))
    assert not np.array_equal(frames[1].image, images[1])


def test_pinhole_calibration_is_scaled_to_the_image_and_not_remapped() -> None:
    intake = _intake()
    img = np.zeros((64, 96, 3), np.uint8)
    intake.push_image(5, img, calibration_from_arrays(K, 192, 128, "plumb_bob", [0.0] * 5))
    frame = intake.take_all()[0]
    assert frame.image is img and intake.undistorter.maps_built == 0
    np.testing.assert_allclose(frame.K[0, 0], 100.0)


def test_unsupported_distortion_is_an_input_error() -> None:
    with pytest.raises(EstimatorInputError, match="not supported"):
        _intake().push_image(1, np.zeros((8, 8, 3), np.uint8), calibration_from_arrays(K, 8, 8, "weird", [0.1]))
