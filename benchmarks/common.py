"""Shared helpers of the benchmark scripts (their JSON goes through ``dynadepth_core.files.write_json_atomic``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch


def call_times(fn: Callable[[], object], repeats: int, device: str | torch.device = "cpu",
               warmup: bool = False) -> list[float]:
    """Wall seconds of each of ``repeats`` calls of ``fn``; CUDA work is synchronised around every call.

    ``warmup``: one untimed call first (lazy initialisation, oneDNN primitive creation).
    """
    cuda = torch.device(device).type == "cuda"
    if warmup:
        fn()
    times = []
    for _ in range(repeats):
        if cuda:
            torch.cuda.synchronize()
        t = time.perf_counter()
        fn()
        if cuda:
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return times


def gtsam_preintegration_loop(batch: Any, samples: int, noise: Any, intervals: int | None = None
                              ) -> Callable[[], None] | None:
    """A Python loop over GTSAM's ``PreintegratedImuMeasurements`` on the first ``intervals`` (default
    all) intervals of ``batch`` (an ``ImuInterval``), with ``noise`` (``ImuNoise``); None without gtsam.

    Each interval: ``integrateMeasurement`` per sample, then the deltas and the covariance are read
    (what our batched preintegration computes too).
    """
    try:
        import gtsam
    except ImportError:
        return None
    params = gtsam.PreintegrationParams.MakeSharedU(0.0)
    params.setGyroscopeCovariance(noise.gyro_noise**2 * np.eye(3))
    params.setAccelerometerCovariance(noise.accel_noise**2 * np.eye(3))
    params.setIntegrationCovariance(np.zeros((3, 3)))
    bias = gtsam.imuBias.ConstantBias(np.full(3, 1e-3), np.full(3, 1e-3))
    gyro, accel, dts = batch.gyro.numpy(), batch.accel.numpy(), batch.dt().numpy()
    count = gyro.shape[0] if intervals is None else min(intervals, gyro.shape[0])

    def loop() -> None:
        for b in range(count):
            pim = gtsam.PreintegratedImuMeasurements(params, bias)
            for i in range(samples - 1):
                pim.integrateMeasurement(accel[b, i], gyro[b, i], dts[b, i])
            pim.deltaRij(), pim.deltaPij(), pim.deltaVij(), pim.preintMeasCov()

    return loop
