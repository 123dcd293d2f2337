"""Benchmark: the tracks' translation error along the travel, per Lucas-Kanade window, on rendered drives.

Usage: ``.venv/bin/python -m benchmarks.tracks_bias --bag NAME=PATH ... [--windows 15/2 9/3 7/3]
[--checkpoint C] [--degrade illumination [--seed S]] [--no-normalise]``

For every consecutive frame pair of each bag (``dynadepth synth`` drives: they have
``/ground_truth/depth`` and ``/ground_truth/odom``), at the network's input size: the translation of
``geometry.tracks.pair_translation`` with the true rotation and (a) the bag's true depth - the tracker
alone - and (b) the depth net's depth (the shipped model unless ``--checkpoint``). Prints, per window
``size/levels``, the mean error along the true step (% of the step: the bias) and the mean |error|
(% of the mean step), and the pairs without an estimate ("fails": the estimator then uses the pose
net's translation). The twelfth session chose the 7 px / 3-level window on the validation drives with
it (docs/RESULTS.md). The ground-truth camera motion comes from ``dynadepth eval``'s trajectory.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
from pathlib import Path

import cv2
import numpy as np

from dynadepth_core.data.bag_reader import BagReader, header_stamp_ns
from dynadepth_core.data.convert import camera_info_K, depth_msg_to_m, image_msg_to_rgb
from dynadepth_core.geometry.tracks import TrackOptions, pair_translation
from dynadepth_core.geometry.undistort import scale_intrinsic_rows


def bag_frames(bag: Path) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray], np.ndarray]:
    """Rendered RGB (H, W, 3) uint8 and true depth (H, W, metres, NaN invalid) by header stamp, and the
    camera's K (the project's message converters, ``data.convert``)."""
    images: dict[int, np.ndarray] = {}
    depths: dict[int, np.ndarray] = {}
    K = np.eye(3)
    reader = BagReader(bag)
    topics = ["/camera/image_raw", "/ground_truth/depth", "/camera/camera_info"]
    for topic, t_bag, msgtype, raw in reader.raw_messages(topics):
        m = reader.deserialize(raw, msgtype)
        stamp = header_stamp_ns(m, t_bag)
        if topic == "/camera/camera_info":
            K = camera_info_K(m)
        elif topic == "/camera/image_raw":
            images[stamp] = image_msg_to_rgb(m)
        else:
            depths[stamp] = depth_msg_to_m(m)
    return images, depths, K


def camera_motions(bag: Path, stamps: list[int]) -> np.ndarray:
    """(N-1, 4, 4) true ``T_{c_prev c_frame}`` between consecutive ``stamps``, from the eval's trajectory."""
    from dynadepth_core.evaluation.runner import EvalOptions, run_evaluation

    run = run_evaluation(EvalOptions(bag=bag, device="cpu", progress=False,
                                     estimator_options={"visual_translation": "pose_net"}))
    T_w_c, valid = run.gt_trajectory.camera_poses(stamps)
    if not valid.all():
        raise SystemExit(f"{bag}: the ground-truth odometry does not cover every frame")
    return np.stack([np.linalg.inv(T_w_c[i]) @ T_w_c[i + 1] for i in range(len(stamps) - 1)])


def _errors(pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], K: np.ndarray,
            motions: np.ndarray, opts: TrackOptions) -> tuple[float, float, int]:
    along, size, fails = [], [], 0
    for (a, b, depth, _), T in zip(pairs, motions, strict=True):
        est = pair_translation(a, b, depth, K, T[:3, :3], "b", None, opts)
        if est is None:
            fails += 1
            continue
        t = T[:3, 3]
        n = float(np.linalg.norm(t))
        along.append(float((est.t - t) @ t) / n / n)
        size.append(float(np.linalg.norm(est.t - t)))
    steps = float(np.linalg.norm(motions[:, :3, 3], axis=1).mean())
    return 100.0 * float(np.mean(along)), 100.0 * float(np.mean(size)) / steps, fails


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--bag", nargs="+", required=True, help="NAME=PATH of dynadepth synth drives")
    p.add_argument("--windows", nargs="+", default=["15/2", "9/3", "7/3"], help="LK window/levels")
    p.add_argument("--checkpoint", default=None, help="depth net (default: the shipped model)")
    p.add_argument("--degrade", default="none", help="degrade the images as dynadepth eval --degrade does")
    p.add_argument("--seed", type=int, default=0, help="the degradation's draw")
    p.add_argument("--no-normalise", action="store_true", help="track on plain grey images (TrackOptions.normalise)")
    args = p.parse_args(argv)
    from dynadepth_core.estimator import Estimator, EstimatorConfig
    from dynadepth_core.evaluation.degrade import degrade_image

    cfg = EstimatorConfig() if args.checkpoint is None else EstimatorConfig(checkpoint=args.checkpoint)
    runner = Estimator(cfg).runner
    h, w = runner.height, runner.width
    print(f"tracks' error along the true step at {w}x{h}: bias % of the step | mean |e| % of the mean step"
          " (true rotation; true depth / the depth net's)")
    print("| drive | window/levels | true depth: bias, mean |e| | depth net: bias, mean |e| |")
    print("|---|---|---|---|")
    for spec in args.bag:
        name, _, path = spec.partition("=")
        bag = Path(path or name)
        images, depths, K = bag_frames(bag)
        stamps = sorted(images)
        motions = camera_motions(bag, stamps)
        h0, w0 = images[stamps[0]].shape[:2]
        Ks = scale_intrinsic_rows(K, w / w0, h / h0)  # as the estimator: cv2.resize's pixel centres
        pairs = []
        index = {t: i for i, t in enumerate(stamps)}
        rgb = {t: degrade_image(images[t], args.degrade, args.seed, index[t]) for t in stamps}
        for t0, t1 in itertools.pairwise(stamps):
            img_a, img_b = runner.preprocess(rgb[t0]), runner.preprocess(rgb[t1])
            pred = runner.depth_to_numpy(runner.depth(img_b, float(K[0, 0]) / w0), None, None)
            true = cv2.resize(depths[t1], (w, h), interpolation=cv2.INTER_NEAREST)
            pairs.append((img_a[0].float().numpy().copy(), img_b[0].float().numpy().copy(), true, pred))
        for win in args.windows:
            size, levels = (int(x) for x in win.split("/"))
            opts = dataclasses.replace(TrackOptions(), window=size, levels=levels, normalise=not args.no_normalise)
            gt = _errors(pairs, Ks, motions, opts)
            net = _errors([(a, b, d, d) for a, b, _, d in pairs], Ks, motions, opts)
            print(f"| {name} | {win} | {gt[0]:+.2f}, {gt[1]:.2f} (fails {gt[2]}) | {net[0]:+.2f}, {net[1]:.2f}"
                  f" (fails {net[2]}) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
