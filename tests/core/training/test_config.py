"""Training config: the shipped YAMLs load, unknown keys and bad values are named, round trip."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from dynadepth_core.training.config import config_from_dict, load_config, save_config
from dynadepth_core.training.errors import TrainConfigError

from .conftest import tiny_config_dict


@pytest.mark.parametrize("name", ["train_cpu.yaml", "train_cpu_vision_only.yaml", "train_paper.yaml"])
def test_shipped_configs_load(repo_root: Path, name: str) -> None:
    cfg = load_config(repo_root / "config" / name)
    assert (cfg.model.height, cfg.model.width) in ((96, 320), (192, 640))
    assert cfg.loss.imu_photo == 0.5 and cfg.loss.consistency == 0.01 and cfg.loss.vg == 1e-3
    assert cfg.loss.smoothness == 1e-3 and cfg.optim.lr == 1e-4


REPO = Path(__file__).resolve().parents[3]


def test_vision_only_config_has_every_imu_term_off(repo_root: Path) -> None:
    m = load_config(repo_root / "config" / "train_cpu_vision_only.yaml").method
    assert not (m.use_ekf or m.imu_photo or m.consistency or m.vg)


def test_unknown_key_is_named(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"optim": {"lerning_rate": 1e-4}}))
    with pytest.raises(TrainConfigError, match=r"bad\.yaml.*unknown config key 'optim\.lerning_rate'"):
        load_config(path)
    with pytest.raises(TrainConfigError, match=r"unknown config key 'model\.hieght'"):
        config_from_dict({"model": {"hieght": 96}})
    with pytest.raises(TrainConfigError, match="unknown config key 'trainer'"):
        config_from_dict({"trainer": {}})


def test_bad_values_are_named() -> None:
    with pytest.raises(TrainConfigError, match=r"'optim\.batch_size' must be an integer"):
        config_from_dict({"optim": {"batch_size": 2.5}})
    with pytest.raises(TrainConfigError, match=r"method\.velocity_source"):
        config_from_dict({"method": {"velocity_source": "radar"}})
    with pytest.raises(TrainConfigError, match="vg_net"):
        config_from_dict({"model": {"vg_net": "none"}, "method": {"velocity_source": "gnss", "gnss_velocity": "nets"}})
    with pytest.raises(TrainConfigError, match=r"'gt_odom' was renamed: use oracle"):
        config_from_dict({"method": {"velocity_source": "gt_odom"}})
    with pytest.raises(TrainConfigError, match=r"unknown config key 'method\.gravity_source'"):
        config_from_dict({"method": {"gravity_source": "net"}})
    with pytest.raises(TrainConfigError, match=r"data\.frame_stride must be a whole number >= 1, got 0"):
        config_from_dict({"data": {"frame_stride": 0}})
    assert config_from_dict({"data": {"frame_stride": 3}}).data.frame_stride == 3


def test_oracle_is_never_the_default() -> None:
    """Ground truth must never be the default scale source (issue #18): not in code, not in the configs."""
    from dynadepth_core.training.config import TrainConfig
    from dynadepth_core.training.recipe import load_recipe

    assert TrainConfig().method.velocity_source != "oracle"
    for name in ("train_cpu.yaml", "train_paper.yaml", "train_cpu_vision_only.yaml"):
        assert load_config(REPO / "config" / name).method.velocity_source in ("gnss", "imu"), name
    recipe = load_recipe(REPO / "config" / "ship.yaml")  # also checks the recipe's config (check_recipe)
    assert load_config(REPO / recipe.dynadepth_config).method.velocity_source in ("gnss", "imu")
    with pytest.raises(TrainConfigError, match="multiples of 32"):
        config_from_dict({"model": {"height": 100}})


def test_resolved_config_round_trips(tmp_path: Path) -> None:
    cfg = config_from_dict(tiny_config_dict())
    save_config(cfg, tmp_path / "config.yaml")
    again = load_config(tmp_path / "config.yaml")
    assert again == cfg
    assert again.optim.lr == 1e-3 and again.model.scales == (0,)
