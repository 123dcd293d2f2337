"""DynaDepthModel: metric depth head init, pose covariance bounds, v/g heads, presets, config dicts."""

from __future__ import annotations

import pytest
import torch

from dynadepth_core.nets import ModelConfig, NetError, build_model, preset_config
from dynadepth_core.nets.depth_decoder import depth_to_logit, sigmoid_to_depth
from dynadepth_core.nets.pose_net import bounded_variance


def tiny(**kw: object) -> ModelConfig:
    base = dict(
        encoder_width=0.125,
        pose_encoder_width=0.125,
        decoder_width=0.25,
        height=64,
        width=128,
        scales=(0, 1),
        vg_net="shared",
    )
    base.update(kw)
    return ModelConfig(**base)  # type: ignore[arg-type]


def test_first_depth_is_about_ten_metres() -> None:
    torch.manual_seed(0)
    model = build_model(preset_config("cpu"))
    with torch.no_grad():
        depth = model.predict_depth(torch.rand(2, 3, 96, 320))
    assert depth.shape == (2, 1, 96, 320)
    assert 9.0 < float(depth.median()) < 11.0
    assert float(depth.min()) > 7.0 and float(depth.max()) < 14.0


def test_disparity_mapping_spans_the_metric_range() -> None:
    assert float(sigmoid_to_depth(torch.tensor(0.0), 0.1, 100.0)) == pytest.approx(100.0)
    assert float(sigmoid_to_depth(torch.tensor(1.0), 0.1, 100.0)) == pytest.approx(0.1)
    s = torch.sigmoid(torch.tensor(depth_to_logit(10.0, 0.1, 100.0)))
    assert float(sigmoid_to_depth(s, 0.1, 100.0)) == pytest.approx(10.0, rel=1e-5)


def test_pose_outputs_start_small_and_covariance_is_bounded() -> None:
    torch.manual_seed(0)
    model = build_model(tiny())
    a, b = torch.rand(3, 3, 64, 128), torch.rand(3, 3, 64, 128)
    with torch.no_grad():
        pose = model.pose(a, b)
    assert pose.phi.shape == (3, 3) and pose.trans.shape == (3, 3) and pose.cov.shape == (3, 6, 6)
    assert float(pose.trans.abs().max()) < 0.05  # heads scaled by 0.01
    var = torch.diagonal(pose.cov, dim1=-2, dim2=-1)
    torch.testing.assert_close(var[:, :3], torch.full((3, 3), 1e-4), rtol=0.1, atol=0)
    torch.testing.assert_close(var[:, 3:], torch.full((3, 3), 1e-2), rtol=0.1, atol=0)
    huge = torch.tensor([-1e6, 0.0, 1e6])
    torch.testing.assert_close(bounded_variance(huge, 1e-2, 2.0), torch.tensor([1e-4, 1e-2, 1.0]))


def test_velocity_gravity_heads() -> None:
    torch.manual_seed(0)
    a, b = torch.rand(2, 3, 64, 128), torch.rand(2, 3, 64, 128)
    for kind in ("shared", "separate"):
        v, g = build_model(tiny(vg_net=kind)).velocity_gravity(a, b)
        assert v.shape == g.shape == (2, 3)
        # gravity starts at the level-camera prior (camera y down => g up is -y)
        assert float((g - torch.tensor([0.0, -9.80665, 0.0])).abs().max()) < 2.0
    with pytest.raises(NetError, match="vg_net='none'"):
        build_model(tiny(vg_net="none")).velocity_gravity(a, b)


def test_predict_depth_resizes_other_input_sizes() -> None:
    model = build_model(tiny())
    assert model.predict_depth(torch.rand(1, 3, 50, 90)).shape == (1, 1, 50, 90)


def test_config_validation_and_dict_round_trip() -> None:
    cfg = preset_config("paper")
    assert (cfg.height, cfg.width, cfg.encoder_width) == (192, 640, 1.0)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(NetError, match="multiples of 32"):
        ModelConfig(height=100).validate()
    with pytest.raises(NetError, match="unknown model config key"):
        ModelConfig.from_dict({"hieght": 96})
    with pytest.raises(NetError, match="unknown model preset"):
        preset_config("gpu")


def _K(fx: float, w: int, h: int) -> torch.Tensor:
    return torch.tensor([[fx, 0.0, w / 2], [0.0, fx, h / 2], [0.0, 0.0, 1.0]])


def test_focal_normalised_depth_scales_with_fx_over_width() -> None:
    torch.manual_seed(0)
    plain = build_model(tiny())
    focal = build_model(tiny(focal_ref_over_width=0.5))
    focal.load_state_dict(plain.state_dict())
    img = torch.rand(1, 3, 64, 128)
    with torch.no_grad():
        base = plain.predict_depth(img)
        same = focal.predict_depth(img, _K(64.0, 128, 64))  # fx/W = 0.5 = the reference: unchanged
        wide = focal.predict_depth(img, _K(38.4, 128, 64))  # fx/W = 0.3: a wider lens, nearer depth
        # fx/W does not change when the image (and K with it) is resized: same depth, resized
        big = focal.predict_depth(torch.nn.functional.interpolate(img, size=(128, 256)), _K(76.8, 256, 128))
    torch.testing.assert_close(same, base)
    torch.testing.assert_close(wide, base * 0.6)
    assert big.shape == (1, 1, 128, 256)
    torch.testing.assert_close(float(big.median()), float(wide.median()), rtol=0.05, atol=0.0)
    with pytest.raises(NetError, match=r"focal-normalised.*intrinsics K"):
        focal.predict_depth(img)
    with pytest.raises(NetError, match="positive finite fx"):
        focal.predict_depth(img, _K(0.0, 128, 64))
    assert plain.focal_factor(None, 128) is None  # the original model ignores K
    with pytest.raises(NetError, match="focal_ref_over_width"):
        tiny(focal_ref_over_width=-1.0).validate()
    cfg = tiny(focal_ref_over_width=0.58)
    assert ModelConfig.from_dict(cfg.to_dict()).focal_ref_over_width == 0.58
    old = cfg.to_dict()
    del old["focal_ref_over_width"]  # checkpoints from before the field load as the original model
    assert ModelConfig.from_dict(old).focal_ref_over_width == 0.0
