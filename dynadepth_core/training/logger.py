"""Rank-0 training logs: a CSV of losses/metrics and TensorBoard event files in the run directory.

CSV columns are fixed (:data:`CSV_COLUMNS`) so runs can be compared; empty cells mean "not
measured at this step" (e.g. validation columns between validations). On ``--resume`` the rows
after the resumed step are dropped, so the CSV always describes one consistent run.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

from dynadepth_core.files import write_text_atomic

CSV_COLUMNS = (
    "step",
    "epoch",
    "lr",
    "loss",
    "loss_vis",
    "loss_smooth",
    "loss_imu",
    "loss_cons",
    "loss_vg",
    "loss_gc",
    "loss_occ",
    "ego_var_rot",
    "ego_var_trans",
    "ego_var_rx",
    "ego_var_ry",
    "ego_var_rz",
    "ego_var_tx",
    "ego_var_ty",
    "ego_var_tz",
    "ekf_gain",
    "ekf_gain_trans",
    "ekf_gain_tx",
    "ekf_gain_ty",
    "ekf_gain_tz",
    "vg_valid",
    "align_windows_good",
    "align_scale_median",
    "align_frames_covered",
    "align_gain_x",
    "align_gain_y",
    "align_gain_z",
    "pose_trans_norm",
    "imu_trans_norm",
    "speed_pred",
    "gravity_pred",
    "val_abs_rel",
    "val_scale_mean",
    "val_scale_std",
    "val_samples",
    "sec_per_step",
    "samples_per_s",
    "nonfinite_skipped",
)


class RunLogger:
    """Append rows to ``RUN_DIR/metrics.csv`` and scalars to ``RUN_DIR/tensorboard/``."""

    def __init__(self, run_dir: Path, resume_step: int | None = None, tensorboard: bool = True) -> None:
        self.path = run_dir / "metrics.csv"
        rows: list[dict[str, str]] = []
        if resume_step is not None and self.path.exists():
            with open(self.path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if r.get("step") and int(r["step"]) <= resume_step]
        buf = io.StringIO(newline="")
        w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
        write_text_atomic(self.path, buf.getvalue())
        self.writer: Any = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(run_dir / "tensorboard"), purge_step=resume_step)

    def log(self, step: int, values: dict[str, float]) -> None:
        """Write one CSV row (missing columns empty) and the finite scalars to TensorBoard."""
        row = {
            k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.6g}")
            for k, v in values.items()
            if k in CSV_COLUMNS
        }
        row["step"] = str(step)
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore").writerow(row)
        if self.writer is not None:
            for k, v in values.items():
                if k in ("step", "epoch") or v is None or not math.isfinite(float(v)):
                    continue
                group = "val" if k.startswith("val_") else "train"
                self.writer.add_scalar(f"{group}/{k}", float(v), step)
            self.writer.flush()

    def close(self) -> None:
        """Close the TensorBoard writer."""
        if self.writer is not None:
            self.writer.close()


def read_metrics(path: str | Path) -> list[dict[str, str]]:
    """Rows of a run's ``metrics.csv`` (for reports and tests)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
