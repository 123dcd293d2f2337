"""Networks of DynaDepth: ResNet encoders, the metric depth decoder, the pose net with learned
uncertainty and the velocity/gravity nets, behind the :class:`DynaDepthModel` facade."""

from dynadepth_core.nets.errors import NetError
from dynadepth_core.nets.model import PRESETS, DynaDepthModel, ModelConfig, build_model, preset_config
from dynadepth_core.nets.pose_net import PoseOutput

__all__ = ["PRESETS", "DynaDepthModel", "ModelConfig", "NetError", "PoseOutput", "build_model", "preset_config"]
