"""dynadepth_core.evaluation: the paper's depth metrics, ego-motion and uncertainty metrics, reports.

Modules (docs/EVALUATION.md):

* :mod:`.metrics` - AbsRel, SqRel, RMSE, RMSE_log, delta accuracies, median-scaled and metric, scale ratio;
* :mod:`.pose_metrics` - RPE, ATE (evo alignment), NEES and 1/2/3-sigma shares;
* :mod:`.velodyne` - lidar scans -> sparse ground-truth depth (monodepth2 protocol);
* :mod:`.runner` - one pass of the node's estimator over a bag (``dynadepth eval``), with
  :mod:`.bag_context` (topics, extrinsics), :mod:`.gt` (ground truth), :mod:`.degrade`;
* :mod:`.summary` - the eval JSON contract; :mod:`.report`, :mod:`.plots` - HTML + PNG report;
* :mod:`.ablation` - ``dynadepth ablate`` (paper Tables 3 and 4); :mod:`.tables` - markdown tables.
"""

from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.metrics import DEPTH_KEYS, DepthAccumulator, depth_metrics, median_scale
from dynadepth_core.evaluation.pose_metrics import ate, nees, nees_summary, rpe

__all__ = [
    "DEPTH_KEYS",
    "DepthAccumulator",
    "EvaluationError",
    "ate",
    "depth_metrics",
    "median_scale",
    "nees",
    "nees_summary",
    "rpe",
]
