"""Post-hoc shared v/g head: only the head changes, and it learns the odometry's v and g."""

from __future__ import annotations

from typing import Any

import torch

from dynadepth_core.nets import ModelConfig, build_model
from dynadepth_core.training.vg_head import fit_shared_vg_head, vg_errors

from .conftest import TINY_H, TINY_W


def test_fitted_head_learns_v_and_g_and_leaves_depth_alone(tiny_datasets: tuple[Any, Any]) -> None:
    torch.manual_seed(0)
    cfg = ModelConfig(
        encoder_width=0.125,
        pose_encoder_width=0.125,
        decoder_width=0.25,
        height=TINY_H,
        width=TINY_W,
        scales=(0,),
        vg_net="none",
    )
    model = build_model(cfg).eval()
    train = tiny_datasets[0]
    fitted = fit_shared_vg_head(model, train, steps=40, batch_size=4, lr=3e-3, show_progress=False)
    assert fitted.cfg.vg_net == "shared"
    before = vg_errors(fitted.__class__(fitted.cfg), train)  # an unfitted head of the same layout
    after = vg_errors(fitted, train)
    assert after["v_err_m_s"] < 0.5 * before["v_err_m_s"]
    assert after["g_angle_err_deg"] < 5.0
    x = torch.rand(1, 3, TINY_H, TINY_W)
    with torch.no_grad():
        torch.testing.assert_close(fitted.predict_depth(x), model.predict_depth(x))
