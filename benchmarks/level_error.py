"""What bounds the camera + IMU odometry of a drive: the depth net's level error, measured (issue #15).

    python -m benchmarks.level_error --bag NAME=BAG [NAME=BAG ...] [--degrade none moving-objects ...]
        [--checkpoint CKPT] [--estimator-config EST.yaml] [--set key=value ...] [--cache DIR]
        [--tau 1 3] [--json OUT.json]

The tracks' translation (``visual_translation: tracks``) has the scale of the depth it was lifted with,
so its error along the direction of travel is the depth net's level in that frame. Per pass (the
``dynadepth eval`` pass of ``benchmarks.eval_odometry``, same options and cache):

* the level error ``e_k = log(|t_tracks| / |t_true|)`` of each interval: its drive mean, its RMS, and its
  white-noise-equivalent 1-sigma over a horizon of N intervals, ``sqrt(N var(mean of N consecutive))``
  (drive mean removed), N = 1, 2, 3, 5, 10, 20. A white error gives the same figure for every N; the
  filter's model of the tracks assumes one such figure (``EstimatorConfig.tracks_rel_sigma[0]``, 5.6 %);
* the along-track error (signed, % of the true step; RMS) of the tracks, the camera + IMU filter and
  IMU-only dead reckoning, and the camera + IMU filter's 1-sigma of the forward *acceleration offset* (the
  gravity estimate's and the accelerometer bias's components along the velocity, combined) at its start
  and at the drive's end: a car's IMU cannot tell a constant forward acceleration from a pitch of gravity
  or a bias, so only the tracks can shrink it;
* **oracle rows** (ground truth used on purpose; evaluation only): the camera + IMU filter rerun on tracks
  whose level error was removed, ``t <- t exp(-c_k)``: all of it (``c = e``), its part slower than
  ``tau`` seconds (a causal exponential average of e with time constant tau), its part faster than
  ``tau`` (e minus that average), and its drive median (the drive's level; a median because under degraded
  images single frames err by +20 % and more, and the filter's chi^2 gate refuses those). What the filter
  reaches with each part gone says which part of the depth net's error the fused figure is made of. Under
  degraded images the partial rows mix with the gate: a part computed with the spikes in it, removed from
  the frames the gate keeps, can leave those frames worse off than before (then the row exceeds the pass's).

RPE is the evaluation summary's (``rpe_trans_m / gt_step_m`` of the ``fused`` row, % of the step).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.eval_odometry import add_pass_arguments, estimator_options, named_bags, run_pass
from dynadepth_core.files import write_json_atomic

HORIZONS = (1, 2, 3, 5, 10, 20)


def white_equivalent_sigma(e: np.ndarray, n: int) -> float:
    """:func:`pooled_white_equivalent_sigma` of one drive: ``sqrt(n E[m^2])`` over the means m of its
    consecutive, non-overlapping blocks of ``n`` values (its mean removed). For white noise of 1-sigma s it
    is ~s for every n; an error correlated over more than n values makes it grow with n. NaN under 2 blocks."""
    return pooled_white_equivalent_sigma([e], n)


def pooled_white_equivalent_sigma(errors: list[np.ndarray], n: int) -> float:
    """The white-noise-equivalent 1-sigma of level errors over a horizon of ``n`` intervals, several drives
    pooled: each drive's values cut into B consecutive, non-overlapping blocks of ``n`` (a remainder dropped),
    the blocks' mean removed, ``sqrt(n sum(m^2) / sum(B - 1))`` over the block means m of all drives (B - 1:
    removing a drive's mean takes one block's worth; a 60-interval drive holds only 3 blocks of 20). NaN
    when no drive has 2 blocks."""
    total, dof = 0.0, 0
    for e in errors:
        x = np.asarray(e, dtype=np.float64)
        x = x[np.isfinite(x)]
        blocks = len(x) // n
        if blocks < 2:
            continue
        m = x[: blocks * n].reshape(blocks, n).mean(axis=1)
        total += float(np.sum((m - m.mean()) ** 2))
        dof += blocks - 1
    return float(np.sqrt(n * total / dof)) if dof else float("nan")


def slow_part(e: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    """The causal exponential average of ``e`` with time constant ``tau_s`` (the first value starts it):
    the part of the level error slower than tau. NaNs are skipped (the average holds)."""
    a = float(np.exp(-dt_s / tau_s))
    out = np.zeros(len(e))
    acc = None
    for k, x in enumerate(np.asarray(e, dtype=np.float64)):
        if np.isfinite(x):
            acc = x if acc is None else a * acc + (1.0 - a) * x
        out[k] = 0.0 if acc is None else acc
    return out


def along_track(est: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Signed error of ``est`` (M, 3) along the true translations ``gt`` (M, 3), as a fraction of |gt|."""
    n = np.linalg.norm(gt, axis=1)
    return ((est - gt) * gt).sum(axis=1) / np.maximum(n, 1e-9) ** 2


def _level_corrector(corrections: dict[tuple[int, int], float]) -> Callable[[Any], None]:
    """A ``run_pass`` ``configure`` hook: the estimator's tracks translation of interval (t0, t1) times
    ``exp(-corrections[(t0, t1)])`` (the filter, the alignment and the ``vision`` row all see it)."""

    def configure(est: Any) -> None:
        original = est._tracks_translation

        def corrected(prev: Any, uv: Any, depth: Any, frame: Any, trans: Any, cov_vis: Any) -> Any:
            t, cov = original(prev, uv, depth, frame, trans, cov_vis)
            c = corrections.get((int(prev.stamp_ns), int(frame.stamp_ns)))
            if c is None or not est._translation_from_tracks:
                return t, cov
            f = float(np.exp(-c))
            return t * f, cov * (f * f)

        est._tracks_translation = corrected

    return configure


def offset_sigma(state: Any, T_cb: np.ndarray) -> float | None:
    """1-sigma [m/s^2] of a filter state's forward acceleration offset: gravity's and the accelerometer bias's
    components along the velocity, ``u.g + u.(R_cb b_a)``, from their covariance blocks and cross terms
    (None without a state or while the vehicle stands)."""
    if state is None:
        return None
    v = np.asarray(state.v_ck, dtype=np.float64).reshape(-1)
    if np.linalg.norm(v) < 0.5:
        return None
    u = v / np.linalg.norm(v)
    w = np.zeros(18)
    w[9:12] = u
    w[15:18] = np.asarray(T_cb, dtype=np.float64)[:3, :3].T @ u
    P = np.asarray(state.P0, dtype=np.float64).reshape(18, 18)
    return float(np.sqrt(max(float(w @ P @ w), 0.0)))


def level_report(bag: Path, checkpoint: str | None, degrade: str, options: dict[str, Any], cache: Path | None,
                 taus: tuple[float, ...]) -> dict[str, Any]:
    """One pass and its oracle reruns (module doc); returns the figures."""
    from dynadepth_core.evaluation.summary import motion_arrays, summarize

    holder: list[Any] = []
    run = run_pass(bag, checkpoint, degrade, options, cache, None, configure=holder.append)
    arrays = motion_arrays(run)
    if arrays is None:
        raise SystemExit(f"{bag}: no ground-truth odometry to score against")
    summary = summarize(run)
    est = holder[0]
    T_cb = est._T_cb_np

    def rpe(s: dict[str, Any]) -> float:
        row = s["ego_motion"]["fused"]
        return float(100.0 * row["rpe_trans_m"] / row["gt_step_m"])

    t_gt = arrays.T_gt[:, :3, 3]
    t_vis = arrays.est["vision"][:, :3, 3]
    e = np.log(np.linalg.norm(t_vis, axis=1) / np.maximum(np.linalg.norm(t_gt, axis=1), 1e-9))
    ok = np.isfinite(e)
    dt_s = float(np.median([(b - a) * 1e-9 for a, b in arrays.pairs]))
    out: dict[str, Any] = {
        "intervals": int(ok.sum()),
        "level_error": [float(x) for x in e[ok]],
        "level_mean_pct": float(100 * np.mean(e[ok])),
        "level_rms_pct": float(100 * np.sqrt(np.mean(e[ok] ** 2))),
        "white_equivalent_pct": {str(n): 100 * white_equivalent_sigma(e[ok], n) for n in HORIZONS},
        "along_track_rms_pct": {},
        "offset_sigma_m_s2": {"start": None if est.alignment is None else offset_sigma(est.alignment.state, T_cb),
                              "end": offset_sigma(est._vio_state if est._vio_state is not None else est._state, T_cb)},
        "fused_rpe_pct": rpe(summary),
        "oracle_fused_rpe_pct": {},
    }
    for source in ("vision", "fused", "imu"):
        a = along_track(arrays.est[source][:, :3, 3], t_gt)
        a = a[np.isfinite(a)]
        out["along_track_rms_pct"][source] = float(100 * np.sqrt(np.mean(a**2))) if len(a) else None
    e0 = np.where(ok, e, 0.0)
    variants: dict[str, np.ndarray] = {"all": e0, "drive_median": np.where(ok, float(np.median(e[ok])), 0.0)}
    for tau in taus:
        slow = slow_part(np.where(ok, e, np.nan), tau, dt_s)
        variants[f"slower_than_{tau:g}s"] = np.where(ok, slow, 0.0)
        variants[f"faster_than_{tau:g}s"] = np.where(ok, e - slow, 0.0)
    for name, c in variants.items():
        corrections = {pair: float(c[k]) for k, pair in enumerate(arrays.pairs) if ok[k]}
        rerun = run_pass(bag, checkpoint, degrade, options, cache, None, configure=_level_corrector(corrections))
        out["oracle_fused_rpe_pct"][name] = rpe(summarize(rerun))
    return out


def _fmt(x: float | None) -> str:
    return "–" if x is None else f"{x:.3f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_pass_arguments(parser)
    parser.add_argument("--tau", nargs="+", type=float, default=[1.0, 3.0], help="time constants [s] of the split")
    args = parser.parse_args(argv)
    if any(not t > 0 for t in args.tau):
        raise SystemExit(f"--tau {args.tau}: time constants must be > 0 seconds")
    options = estimator_options(args)
    if options.get("visual_translation", "tracks") != "tracks":
        raise SystemExit(f"visual_translation {options['visual_translation']!r}: this benchmark measures the tracks' "
                         "level error; use visual_translation: tracks (the default)")
    results: dict[str, Any] = {"estimator_options": options, "tau_s": args.tau, "drives": {}}
    by_degrade: dict[str, list[np.ndarray]] = {}
    for name, bag in named_bags(args.bag):
        for degrade in args.degrade:
            label = name if degrade == "none" else f"{name}_{degrade}"
            r = level_report(bag, args.checkpoint, degrade, options, args.cache, tuple(args.tau))
            results["drives"][label] = r
            by_degrade.setdefault(degrade, []).append(np.asarray(r["level_error"]))
            we = " ".join(f"{n}:{v:.2f}" for n, v in r["white_equivalent_pct"].items())
            at = " / ".join("–" if v is None else f"{v:.2f}" for v in r["along_track_rms_pct"].values())
            off = r["offset_sigma_m_s2"]
            oracle = " ".join(f"{k} {v:.2f}" for k, v in r["oracle_fused_rpe_pct"].items())
            print(f"{label}: {r['intervals']} intervals | level mean {r['level_mean_pct']:+.2f} % RMS "
                  f"{r['level_rms_pct']:.2f} % | white-equivalent sigma by horizon (intervals:%) {we} | "
                  f"along-track RMS tracks / fused / dead reckoning {at} % | forward acceleration offset "
                  f"1-sigma at the start {_fmt(off['start'])} at the end {_fmt(off['end'])} m/s^2 | "
                  f"fused RPE {r['fused_rpe_pct']:.2f} % | oracle, level error removed: {oracle}", flush=True)
    results["pooled_white_equivalent_pct"] = {}
    for degrade, errors in by_degrade.items():
        pooled = {str(n): 100 * pooled_white_equivalent_sigma(errors, n) for n in HORIZONS}
        results["pooled_white_equivalent_pct"][degrade] = pooled
        print(f"pooled over {len(errors)} drive(s), {degrade}: white-equivalent sigma by horizon (intervals:%) "
              + " ".join(f"{n}:{v:.2f}" for n, v in pooled.items()), flush=True)
    if args.json:
        write_json_atomic(args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
