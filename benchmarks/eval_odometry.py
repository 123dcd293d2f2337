"""The fused-odometry table of issue #15 (docs/EKF.md, RESULTS.md): one command, every drive, every row.

    python -m benchmarks.eval_odometry --bag NAME=BAG [NAME=BAG ...] [--checkpoint CKPT]
        [--degrade none illumination ...] [--estimator-config EST.yaml] [--set key=value ...]
        [--cache DIR] [--max-frames N] [--json OUT.json]

For every bag and degradation, ``dynadepth eval``'s pass (:func:`evaluation.runner.run_evaluation`,
the node's :class:`~dynadepth_core.estimator.Estimator`, GNSS velocity fed when the bag has it) is
run and the ego-motion rows are printed as a Markdown table: ``fused`` (camera + IMU: what a VIO
user gets), ``fused_gnss`` (camera + IMU + GNSS speed), ``vision`` (the pose net alone), ``imu``
(IMU-only dead reckoning from the alignment), ``gnss`` (GNSS velocity integrated with the gyro
attitude): RPE translation [m] and in % of the mean step, drift (SE(3)-aligned ATE / path length),
NEES (6 dof), the per-axis 1-sigma shares (rx ry rz tx ty tz, camera axes), the mean (e/sigma)^2 of
the translation axes (ideal 1; ``nees_per_axis``) and the translation's mean error per camera axis in %
of the step (``trans_bias_pct``: the systematic part).

``--cache DIR`` memoises the networks' outputs per (bag, degradation, checkpoint, frames) so that
filter settings can be compared in seconds (``--set unmodelled_accel=0.3``): the first run records
the pose net's outputs and each frame's network-size depth (the tracks' translation lifts its points
with it), later runs replay them through the very same estimator (same numbers to the digit). Until
2026-12-24 the cache skipped the depth net and handed the estimator a constant 10 m depth, which the
tracks' translation (the default since the eleventh session) then used: cached runs scored the
fused odometry 5.9 % instead of 1.9 % on one validation drive. Without ``--cache`` the networks run
every time. Ground truth is read by the evaluator only, for the scores.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.files import write_json_atomic

ROWS = ("fused", "fused_gnss", "vision", "pose_net", "imu", "gnss")
LAST_ESTIMATOR: list[Any] = [None]  # the estimator of the last cached pass (diagnostics)


def _digest(img: Any) -> str:
    """Hash of a preprocessed network input (1, 3, h, w): the cache's key for what the nets saw."""
    arr = np.ascontiguousarray(img.detach().to("cpu").float().numpy())
    return hashlib.blake2b(arr.data, digest_size=16).hexdigest()


class CachedRunner:
    """Wraps ``ModelRunner``: pose outputs and depth maps recorded into / replayed from ``store``
    (keyed by hashes of the network inputs; a depth as its network-size (1, 1, h, w) float32 output,
    resized and masked on the way out by the real ``depth_to_numpy``). ``preprocess`` is the real one
    (cheap), so the estimator's tracks run on the real images; they run synchronously here."""

    def __init__(self, real: Any, store: dict[str, Any], record: bool) -> None:
        self._real, self._store, self._record = real, store, record
        self.height, self.width = real.height, real.width
        self.precision_name, self.backend, self.backend_note = real.precision_name, real.backend, real.backend_note
        self.parallel = False
        self.pose_derotate = real.pose_derotate

    def preprocess(self, image: np.ndarray) -> Any:
        return self._real.preprocess(image).clone()

    def _miss(self, key: str) -> None:
        if not self._record:
            raise KeyError(f"cache miss ({key}): delete the cache file to record again")

    def pose_async(self, a: Any, b: Any, with_vg: bool = False, rotation: Any = None) -> Any:
        key = f"{_digest(a)}:{_digest(b)}:{int(with_vg)}"
        if rotation is not None:  # a derotating pose net's input depends on the gyro's rotation too
            key += ":" + hashlib.blake2b(np.round(np.asarray(rotation[1], np.float64), 7).tobytes(),
                                         digest_size=8).hexdigest()
        if key not in self._store:
            self._miss(key)
            self._store[key] = self._real.pose(a, b, with_vg, rotation)
        out = self._store[key]
        return lambda: out

    def run_async(self, fn: Any, *args: Any) -> Any:
        return functools.partial(fn, *args)

    def depth(self, img: Any, fx_over_w: float | None = None) -> Any:
        import torch

        key = f"depth:{_digest(img)}:{fx_over_w!r}"
        if key not in self._store:
            self._miss(key)
            self._store[key] = self._real.depth(img, fx_over_w).to("cpu", torch.float32).numpy().copy()
        return torch.from_numpy(self._store[key])

    def depth_to_numpy(self, depth: Any, out_size: tuple[int, int] | None, max_depth_m: float | None) -> np.ndarray:
        return self._real.depth_to_numpy(depth.clone(), out_size, max_depth_m)


def _checkpoint_tag(checkpoint: str | None) -> str:
    from dynadepth_core.training.checkpoint import default_checkpoint_path

    path = Path(checkpoint) if checkpoint else Path(default_checkpoint_path())
    st = path.stat()
    return hashlib.blake2b(f"{path.resolve()}:{st.st_size}:{st.st_mtime_ns}".encode(), digest_size=6).hexdigest()


def evaluate(bag: Path, checkpoint: str | None, degrade: str, estimator_options: dict[str, Any],
             cache: Path | None, max_frames: int | None) -> dict[str, Any]:
    """One ``dynadepth eval`` pass (optionally through the pose-net cache); returns its JSON summary."""
    from dynadepth_core.evaluation.summary import summarize

    return summarize(run_pass(bag, checkpoint, degrade, estimator_options, cache, max_frames))


def run_pass(bag: Path, checkpoint: str | None, degrade: str, estimator_options: dict[str, Any],
             cache: Path | None, max_frames: int | None,
             configure: Callable[[Any], None] | None = None) -> Any:
    """One ``dynadepth eval`` pass (optionally through the pose-net cache); returns the ``EvalRun``.
    ``configure``: called with the pass's ``Estimator`` once it is built (diagnostics such as
    ``benchmarks.level_error``'s oracle rows; None for every table)."""
    from dynadepth_core.evaluation import runner as runner_mod
    from dynadepth_core.evaluation.runner import EvalOptions, run_evaluation

    options = EvalOptions(bag=bag, checkpoint=checkpoint, degrade=degrade, max_frames=max_frames,
                          estimator_options=dict(estimator_options), progress=False)
    if cache is None and configure is None:
        return run_evaluation(options)
    store: dict[str, Any] = {}
    record = False
    path = None
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        path = cache / f"{bag.name}_{degrade}_{max_frames or 'all'}_{_checkpoint_tag(checkpoint)}_v2.npz"
        record = not path.exists()
        store = {} if record else load_store(path)
    original = runner_mod._make_estimator

    def make(opts: Any, ctx: Any) -> Any:
        est = original(opts, ctx)
        if cache is not None:
            est.runner = CachedRunner(est.runner, store, record)
        if configure is not None:
            configure(est)
        LAST_ESTIMATOR[0] = est
        return est

    runner_mod._make_estimator = make  # type: ignore[assignment]
    try:
        run = run_evaluation(options)
    finally:
        runner_mod._make_estimator = original  # type: ignore[assignment]
    if record and path is not None:
        save_store(store, path)
    return run


def save_store(store: dict[str, Any], path: Path) -> None:
    """The cache as plain arrays (``.npz``, no pickle), written atomically (temp + rename).

    store: key -> ``(phi (3,), trans (3,), cov (6, 6), (v, g) | None)`` as ``ModelRunner.pose`` returns,
    or ``"depth:..."`` -> the depth net's (1, 1, h, w) output."""
    arrays: dict[str, Any] = {}  # ndarrays (Any: numpy's savez stub would match them to allow_pickle)
    for key, value in store.items():
        if key.startswith("depth:"):
            arrays[f"{key}|depth"] = value
            continue
        phi, trans, cov, vg = value
        arrays[f"{key}|phi"], arrays[f"{key}|trans"], arrays[f"{key}|cov"] = phi, trans, cov
        if vg is not None:
            arrays[f"{key}|v"], arrays[f"{key}|g"] = vg
    tmp = path.with_suffix(".tmp")
    with tmp.open("wb") as handle:
        np.savez(handle, **arrays)
    tmp.replace(path)


def load_store(path: Path) -> dict[str, Any]:
    """Inverse of :func:`save_store`."""
    with np.load(path, allow_pickle=False) as data:
        fields: dict[str, dict[str, np.ndarray]] = {}
        for name in data.files:
            key, field = name.rsplit("|", 1)
            fields.setdefault(key, {})[field] = data[name]
    return {k: f["depth"] if "depth" in f else (f["phi"], f["trans"], f["cov"], (f["v"], f["g"]) if "v" in f else None)
            for k, f in fields.items()}


def _fmt(x: Any, spec: str = ".3f") -> str:
    return "–" if x is None else format(float(x), spec)


def table_rows(name: str, summary: dict[str, Any]) -> list[str]:
    """Markdown rows of one drive's ego-motion block."""
    out = []
    ego = summary["ego_motion"]
    for source in ROWS:
        block = ego.get(source)
        if block is None or block.get("rpe_trans_m") is None:
            continue
        step = block.get("gt_step_m") or float("nan")
        axes = block.get("within_sigma_per_axis", {}).get("1sigma")
        axes_s = " ".join(f"{v:.2f}" for v in axes) if axes else "–"
        per_axis = block.get("nees_per_axis")
        nees_s = " ".join(f"{v:.2g}" for v in per_axis[3:]) if per_axis else "–"
        bias = block.get("trans_bias_pct")
        bias_s = " ".join(f"{v:+.2f}" for v in bias) if bias else "–"
        out.append(
            f"| {name} | {source} | {block['rpe_trans_m']:.3f} ({100 * block['rpe_trans_m'] / step:.1f} %) "
            f"| {_fmt(block.get('drift_ate_pct'), '.2f')} | {_fmt(block.get('nees'), '.2f')} "
            f"| {_fmt(block.get('within_sigma', {}).get('1sigma'), '.2f')} | {axes_s} | {nees_s} | {bias_s} |"
        )
    return out


def common_row(name: str, summary: dict[str, Any]) -> str:
    """One markdown row of a drive's ``ego_motion_common`` block (``–`` where it has none)."""
    block = summary.get("ego_motion_common")
    if not block:
        return f"| {name} | – | – | – | – | – |"
    cells = [f"{100 * block[s]['rpe_trans_m'] / block[s]['gt_step_m']:.2f}" if block[s].get("gt_step_m") else "–"
             for s in block["sources"]]  # evaluation.summary.COMMON_SOURCES, the header's order
    return f"| {name} | {block['intervals']}/{block['of']} | " + " | ".join(cells) + " |"


HEADER = ("| drive | source | RPE t [m] (% of step) | drift ATE/len [%] | NEES | ≤1σ (6-DoF) "
          "| ≤1σ per axis rx ry rz tx ty tz | (e/σ)² tx ty tz | bias tx ty tz [% of step] |\n"
          "|---|---|---|---|---|---|---|---|---|")


def _parse_set(items: list[str]) -> dict[str, Any]:
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set {item!r}: use key=value (an EstimatorConfig field)")
        out[key] = yaml.safe_load(value)
    return out


def add_pass_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of one evaluation pass, shared by the benchmarks built on :func:`run_pass`: ``--bag``,
    ``--checkpoint``, ``--degrade``, ``--estimator-config``, ``--set``, ``--cache``, ``--json``."""
    parser.add_argument("--bag", nargs="+", required=True, help="NAME=BAG_DIR (or BAG_DIR: its folder name)")
    parser.add_argument("--checkpoint", default=None, help="model .pt (default: the shipped model)")
    parser.add_argument("--degrade", nargs="+", default=["none"])
    parser.add_argument("--estimator-config", default=None, help="YAML of EstimatorConfig fields")
    parser.add_argument("--set", nargs="*", default=[], help="EstimatorConfig overrides key=value (YAML values)")
    parser.add_argument("--cache", type=Path, default=None, help="pose-net output cache folder (eval_odometry doc)")
    parser.add_argument("--json", type=Path, default=None)


def estimator_options(args: argparse.Namespace) -> dict[str, Any]:
    """``--estimator-config``'s fields, then ``--set``'s overrides."""
    options: dict[str, Any] = {}
    if args.estimator_config:
        from dynadepth_core.estimator.config import read_estimator_yaml

        options.update(read_estimator_yaml(args.estimator_config))
    options.update(_parse_set(args.set))
    return options


def named_bags(items: list[str]) -> list[tuple[str, Path]]:
    """``--bag`` items ``NAME=BAG_DIR`` (or ``BAG_DIR``, named by its folder) as (name, path) pairs."""
    out = []
    for item in items:
        name, sep, path = item.partition("=")
        bag = Path(path if sep else name)
        out.append((name if sep else bag.name, bag))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_pass_arguments(parser)
    parser.add_argument("--max-frames", type=int, default=None)
    args = parser.parse_args(argv)
    options = estimator_options(args)
    results: dict[str, Any] = {"checkpoint": args.checkpoint or "default", "estimator_options": options, "drives": {}}
    print(HEADER)
    common: list[str] = []
    for name, bag in named_bags(args.bag):
        for degrade in args.degrade:
            label = name if degrade == "none" else f"{name}_{degrade}"
            summary = evaluate(bag, args.checkpoint, degrade, options, args.cache, args.max_frames)
            results["drives"][label] = {"ego_motion": summary["ego_motion"], "estimator": summary["estimator"],
                                        "depth": summary["depth"],
                                        "odometry_covariance": summary.get("odometry_covariance"),
                                        "ego_motion_common": summary.get("ego_motion_common")}
            print("\n".join(table_rows(label, summary)), flush=True)
            common.append(common_row(label, summary))
    print("\nSame intervals (where fused, vision, pose_net and imu all have a motion; RPE t, % of the step):")
    print("| drive | intervals | fused | vision (tracks) | pose_net | imu (dead reckoning) |\n"
          "|---|---|---|---|---|---|")
    print("\n".join(common))
    if args.json:
        write_json_atomic(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
