"""Copy a trained run into ``dynadepth_core/models/`` as a shipped model (fp16 ``.pt`` + ``.json``).

    python -m dynadepth_core.training.ship RUN_DIR NAME --data-json DATA.json [--note TEXT]

writes ``models/NAME.pt`` (inference weights only, fp16, loadable with
``training.checkpoint.load_model``) and ``models/NAME.json`` recording the exact training command,
the data (bags, seeds, generation commands), the steps and wall time, the last CSV row and the last
validation row, and the resolved config. Both files are written atomically.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from dynadepth_core.files import write_text_atomic
from dynadepth_core.training.checkpoint import MODELS_DIR, export_inference_checkpoint, read_checkpoint
from dynadepth_core.training.errors import TrainingError
from dynadepth_core.training.logger import read_metrics


def _atomic_json(obj: dict[str, Any], path: Path) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2, default=str) + "\n")


def gain_summary(rows: list[dict[str, Any]], last_fraction: float = 0.1) -> dict[str, float | None]:
    """Mean translation Kalman gain (``ekf_gain_trans``, per axis ``ekf_gain_t{x,y,z}``) over the last
    ``last_fraction`` of the logged training rows; None where not logged (EKF off / old runs)."""
    out: dict[str, float | None] = {}
    n = max(1, round(len(rows) * last_fraction))
    tail = rows[-n:]
    for key, name in (("ekf_gain_trans", "ekf_gain_mean"), ("ekf_gain_tx", "ekf_gain_tx"),
                      ("ekf_gain_ty", "ekf_gain_ty"), ("ekf_gain_tz", "ekf_gain_tz")):
        vals = [float(r[key]) for r in tail if r.get(key) not in (None, "", "nan")]
        out[name] = sum(vals) / len(vals) if vals else None
    return out


def ship_run(
    run_dir: Path,
    name: str,
    data: dict[str, Any] | None = None,
    note: str = "",
    checkpoint: str = "checkpoints/last.pt",
    models_dir: Path = MODELS_DIR,
) -> dict[str, Any]:
    """Export ``run_dir/checkpoint`` to ``models_dir/name.pt`` + ``.json``; returns the JSON record."""
    src = run_dir / checkpoint
    if not src.exists():
        raise TrainingError(f"{src} does not exist: train first (`dynadepth train --out {run_dir}`)")
    ckpt = read_checkpoint(src)
    meta = ckpt.get("meta", {})
    rows = read_metrics(run_dir / "metrics.csv") if (run_dir / "metrics.csv").exists() else []
    val_rows = [r for r in rows if r.get("val_abs_rel")]
    cfg = ckpt.get("train_config", {})
    method = cfg.get("method", {})
    uses_imu = bool(method.get("imu_photo") or method.get("consistency"))
    record = {
        "name": name,
        "file": f"{name}.pt",
        "note": note,
        "exported_at_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": meta.get("command"),
        "steps": meta.get("step"),
        "max_steps": meta.get("max_steps"),
        "wall_time_s": meta.get("wall_time_s"),
        "device": meta.get("device"),
        "world_size": meta.get("world_size"),
        "torch": meta.get("torch"),
        "input_size_hw": meta.get("input_size"),
        "velocity_source": method.get("velocity_source") if uses_imu else "none (vision only)",
        "gnss_velocity": method.get("gnss_velocity") if uses_imu and method.get("velocity_source") == "gnss" else None,
        **(gain_summary(rows) if uses_imu else {}),
        "method": cfg.get("method"),
        "cov_calibration": meta.get("cov_calibration"),
        "depth_level_calibration": meta.get("depth_level_calibration"),
        "bags": meta.get("bags"),
        "val_bags": meta.get("val_bags"),
        "data": data or {},
        "last_metrics_row": rows[-1] if rows else {},
        "last_validation_row": val_rows[-1] if val_rows else {},
        "validation_history": [
            {k: r[k] for k in ("step", "val_abs_rel", "val_scale_mean", "val_scale_std")} for r in val_rows
        ],
        "train_config": cfg,
    }
    models_dir.mkdir(parents=True, exist_ok=True)
    export_inference_checkpoint(src, models_dir / f"{name}.pt", {"shipped_as": name, "note": note}, half=True)
    _atomic_json(record, models_dir / f"{name}.json")
    return record


def main() -> None:
    """Command-line entry (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("name", help="dynadepth_default or vision_only")
    parser.add_argument("--data-json", type=Path, default=None, help="JSON describing the training data")
    parser.add_argument("--note", default="")
    parser.add_argument("--checkpoint", default="checkpoints/last.pt")
    args = parser.parse_args()
    data = json.loads(args.data_json.read_text()) if args.data_json else None
    rec = ship_run(args.run_dir, args.name, data, args.note, args.checkpoint)
    print(f"shipped {args.name}: step {rec['steps']}, last validation {rec['last_validation_row']}")


if __name__ == "__main__":
    main()
