"""Check: the typed training batch (``data/sample.py``) trains exactly like the string-key dicts before it.

Runs the same short trainings with two code trees -- a reference commit (``git archive`` into a temp
dir) and this checkout -- each in its own subprocess with ``PYTHONPATH`` set to that tree, on the
same tiny synthetic bags and seeds, and compares every logged number (losses, EKF gains, speeds,
validation AbsRel), a hash of the final weights, the sensor-only covariance calibration and the
velocity-source benchmark. Cases: gnss/vehicle with validation, gnss/nets (L_vg), oracle (ground
truth in the batch), imu (the alignment table's priors), the constant-velocity ablation, vision-only
with flips, and the uncached ``BagDataset`` path.

    .venv/bin/python benchmarks/check_batch_equivalence.py --ref 45145fb

Prints one line per case and a JSON summary; exit status 1 when a number differs by more than
``--rtol`` (default 1e-6 relative).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
H, W = 64, 128
UNTIMED = {"sec_per_step", "samples_per_s"}


def _model_cfg(**sections: dict[str, Any]) -> dict[str, Any]:
    """The training tests' tiny config (tests/core/training/conftest.py)."""
    cfg: dict[str, Any] = {
        "model": {"encoder_width": 0.125, "pose_encoder_width": 0.125, "decoder_width": 0.25, "height": H,
                  "width": W, "scales": [0], "vg_net": "shared"},
        "data": {"color_jitter": True},
        "method": {"velocity_source": "gnss", "gnss_velocity": "vehicle"},
        "optim": {"lr": 1e-3, "batch_size": 2, "max_steps": 4, "decay_at": 0.5},
        "run": {"precision": "fp32", "num_threads": 1, "log_every": 1, "checkpoint_every": 4, "val_every": 2},
    }
    for name, values in sections.items():
        cfg.setdefault(name, {}).update(values)
    return cfg


def cases(car: str, handheld: str) -> dict[str, tuple[dict[str, Any], str, bool]]:
    """name -> (config dict, bag, with a validation bag)."""
    vision = {"imu_photo": False, "consistency": False, "use_ekf": False, "vg": False}
    return {
        "gnss-vehicle": (_model_cfg(), car, True),
        "gnss-nets": (_model_cfg(method={"velocity_source": "gnss", "gnss_velocity": "nets"}), car, False),
        "oracle": (_model_cfg(method={"velocity_source": "oracle"}), car, False),
        # min_condition 0: the random pose net's windows count as good, so priors reach the IMU terms
        "imu-alignment": (_model_cfg(method={"velocity_source": "imu", "align_window": 10, "align_stride": 5,
                                             "align_start": 0, "align_refresh_every": 2,
                                             "align_min_condition": 0.0}), handheld, False),
        "constant-velocity": (_model_cfg(method={"imu_accel": False}), car, False),
        "vision-flips": (_model_cfg(method=vision, data={"flip_prob": 0.5}), car, True),
        "uncached": (_model_cfg(data={"cache_in_memory": False}), car, False),
    }


def worker(tree: Path, car: str, handheld: str, out: Path) -> None:
    """Train every case with the dynadepth_core of ``tree``; write the numbers to ``out`` (JSON)."""
    import hashlib

    import torch

    import dynadepth_core

    if not Path(dynadepth_core.__file__).resolve().is_relative_to(tree.resolve()):
        raise SystemExit(f"imported {dynadepth_core.__file__}, not the tree {tree}")
    from benchmarks.eval_velocity_sources import source_errors
    from dynadepth_core.data.dataset import BagDataset
    from dynadepth_core.training.calibration import calibrate_run
    from dynadepth_core.training.config import config_from_dict
    from dynadepth_core.training.data import collate
    from dynadepth_core.training.trainer import Trainer, TrainRequest

    torch.set_num_threads(1)
    # every step's logs and every validation at full precision (metrics.csv rounds to 6 digits)
    logged: list[dict[str, float]] = []
    train_step, validate = Trainer.train_step, Trainer.validate

    def recording_step(self: Trainer, batch: Any) -> tuple[bool, dict[str, float]]:
        stepped, logs = train_step(self, batch)
        logged.append({"stepped": float(stepped), **logs})
        return stepped, logs

    def recording_validate(self: Trainer) -> dict[str, float]:
        res = validate(self)
        logged.append({f"val/{k}": v for k, v in res.items()})
        return res

    Trainer.train_step, Trainer.validate = recording_step, recording_validate  # type: ignore[method-assign]
    from dynadepth_core.training import data as data_module

    flip_batch = data_module.flip_batch

    def recording_flip(batch: Any, flip: torch.Tensor) -> Any:
        logged.append({"flipped": float(flip.sum())})  # shows the flip case does flip
        return flip_batch(batch, flip)

    data_module.flip_batch = recording_flip
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, (cfg_dict, bag, with_val) in cases(car, handheld).items():
            run_dir = Path(tmp) / name
            req = TrainRequest(bags=[bag], out_dir=run_dir, val_bags=[car] if with_val else [], device="cpu",
                               quiet=True)
            logged.clear()
            Trainer(config_from_dict(cfg_dict), req).run()
            with open(run_dir / "metrics.csv", newline="") as f:
                csv_rows = [{k: float(v) for k, v in r.items() if v not in ("", None) and k not in UNTIMED}
                            for r in csv.DictReader(f)]
            rows = [*logged, *csv_rows]
            state = torch.load(run_dir / "model.pt", weights_only=True)["model_state"]
            digest = hashlib.sha256()
            for key in sorted(state):
                digest.update(key.encode())
                digest.update(state[key].detach().cpu().contiguous().numpy().tobytes())
            results[name] = {"rows": rows, "weights_sha256": digest.hexdigest()}
            if name == "gnss-vehicle":
                cal = calibrate_run(run_dir, [Path(car)])
                results[name]["calibration"] = {k: cal[k] for k in ("pose_cov_scale", "intervals",
                                                                    "fraction_within_1sigma_vs_sensors_after")}
        ds = BagDataset(car, 96, 320, with_gt=True)
        results["velocity-sources"] = source_errors(collate([ds[i] for i in range(len(ds))]))
    out.write_text(json.dumps(results, indent=1))


def _flatten(x: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(x, dict):
        return {k: v for key, val in x.items() for k, v in _flatten(val, f"{prefix}/{key}").items()}
    if isinstance(x, list):
        return {k: v for i, val in enumerate(x) for k, v in _flatten(val, f"{prefix}[{i}]").items()}
    return {prefix: x}


def compare(ref: dict[str, Any], new: dict[str, Any], rtol: float) -> tuple[list[str], float, int, int]:
    """(mismatches, max relative difference, numbers compared, numbers bit-identical)."""
    a, b = _flatten(ref), _flatten(new)
    bad = [f"{k}: only in {'reference' if k in a else 'new'}" for k in sorted(set(a) ^ set(b))]
    worst, n, same = 0.0, 0, 0
    for k in sorted(set(a) & set(b)):
        x, y = a[k], b[k]
        n += 1
        if isinstance(x, float) and isinstance(y, float | int):
            if (math.isnan(x) and math.isnan(y)) or x == y:
                same += 1
                continue
            rel = abs(x - y) / max(abs(x), abs(y), 1e-30)
            worst = max(worst, rel)
            if rel > rtol:
                bad.append(f"{k}: {x!r} vs {y!r} (rel {rel:.2e})")
        elif x == y:
            same += 1
        else:
            bad.append(f"{k}: {x!r} vs {y!r}")
    return bad, worst, n, same


def _run_tree(tree: Path, car: Path, handheld: Path, out: Path) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(tree), str(car), str(handheld), str(out)]
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise SystemExit(f"training with {tree} failed:\n{proc.stderr[-4000:]}")
    return json.loads(out.read_text())  # type: ignore[no-any-return]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", default="45145fb", help="reference commit (the last one with string-key batches)")
    ap.add_argument("--new", type=Path, default=REPO, help="the tree to check (default: this checkout)")
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--json", type=Path, default=None, help="write the summary here")
    ap.add_argument("--worker", nargs=4, metavar=("TREE", "CAR_BAG", "HANDHELD_BAG", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        tree = Path(args.worker[0])
        sys.path.insert(0, str(tree))
        worker(tree, args.worker[1], args.worker[2], Path(args.worker[3]))
        return 0
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        ref_tree = tmp / "ref"
        archive = subprocess.run(["git", "-C", str(REPO), "archive", args.ref], capture_output=True, check=True)
        (tmp / "ref.tar").write_bytes(archive.stdout)
        with tarfile.open(tmp / "ref.tar") as tar:
            tar.extractall(ref_tree, filter="data")
        bags = {"car": ("--seed", "3", "--frames", "10"), "handheld": ("--motion", "handheld", "--seed", "7",
                                                                       "--frames", "24")}
        for name, extra in bags.items():
            subprocess.run([sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--out", str(tmp / name),
                            "--width", str(W), "--height", str(H), "--workers", "1", "--supersample", "1", *extra],
                           cwd=args.new, check=True, capture_output=True, timeout=600)
        ref = _run_tree(ref_tree, tmp / "car", tmp / "handheld", tmp / "ref.json")
        new = _run_tree(args.new, tmp / "car", tmp / "handheld", tmp / "new.json")
    bad, worst, n, same = compare(ref, new, args.rtol)
    for name in ref:
        r, m = ref[name], new.get(name, {})
        if "rows" in r:
            steps = [row for row in r["rows"] if "stepped" in row]
            losses = [row["loss"] for row in steps if "loss" in row]
            new_losses = [row["loss"] for row in m.get("rows", []) if "stepped" in row and "loss" in row]
            match = "same weights" if r["weights_sha256"] == m.get("weights_sha256") else "WEIGHTS DIFFER"
            extra = {k: [row[k] for row in r["rows"] if k in row] for k in ("vg_valid", "val/val_abs_rel", "flipped")}
            print(f"{name:14s} losses {losses}\n{'':14s}   new {new_losses}  {match}  "
                  + "  ".join(f"{k} {v}" for k, v in extra.items() if v))
    summary = {"ref": args.ref, "numbers_compared": n, "bit_identical": same, "max_rel_diff": worst,
               "mismatches": bad[:20], "ok": not bad}
    print(json.dumps(summary))
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1))
    return 0 if not bad else 1


if __name__ == "__main__":
    raise SystemExit(main())
