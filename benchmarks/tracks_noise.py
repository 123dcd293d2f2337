"""The tracks' translation error per axis of the step, against the covariance the filter is told (issue #15).

    python -m benchmarks.tracks_noise --bag NAME=BAG [NAME=BAG ...] [--degrade none ...]
        [--checkpoint CKPT] [--estimator-config EST.yaml] [--set key=value ...] [--cache DIR] [--json OUT.json]

``visual_translation: tracks`` gives each interval a translation with the covariance of
``geometry.tracks.solve_translation``: the residuals' part plus three relative 1-sigmas of the step,
along it, sideways and up/down across it (``EstimatorConfig.tracks_rel_sigma``). Those three carry what the
residuals cannot see (the depth's level, the gyro's rotation error, depth errors that follow the scene's
layout) and they are *white-noise equivalents*: the
errors are correlated from frame to frame, and a filter that averages frames must not believe it averaged
them away. Per pass (the ``dynadepth eval`` pass of ``benchmarks.eval_odometry``, same options and cache)
the ``vision`` row's error is split along the true step u, across it in the camera's x-z plane (s) and
along u x s (w), in % of the step; per drive and pooled over the drives of a degradation:

* RMS, mean (bias) and lag-1 autocorrelation rho per axis;
* the white-noise equivalent ``RMS sqrt((1 + rho) / (1 - rho))`` (the long-run sigma of an AR(1) error with
  that RMS and rho: how the twelfth session chose the three figures) and, for comparison, the block
  estimate of ``benchmarks.level_error`` over 10 intervals (drive mean removed);
* the 1-sigma the filter was given (median over the intervals), and the figures to configure: the white
  equivalent less the residuals' part, ``sqrt(max(W^2 - r^2, 0))`` with r the median of what the stated
  sigma holds beyond the configured relative term.

Choose the figures on validation drives; the test drives only report.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.eval_odometry import add_pass_arguments, estimator_options, named_bags, run_pass
from benchmarks.level_error import pooled_white_equivalent_sigma
from dynadepth_core.files import write_json_atomic
from dynadepth_core.geometry.tracks import step_axes


def relative_errors(t_est: np.ndarray, t_true: np.ndarray, cov: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """Per interval: the error ``t_est - t_true`` on (u, s, w) (``geometry.tracks.step_axes`` of the true
    step, the axes the tracks' sigmas are stated on), over |t_true| -> (N, 3); with ``cov``
    (N, 3, 3) also the stated 1-sigma on those axes over |t_true| -> (N, 3). Rows where anything is
    non-finite or the step is zero are NaN."""
    n = len(t_true)
    err = np.full((n, 3), np.nan)
    sig = None if cov is None else np.full((n, 3), np.nan)
    for k in range(n):
        size = float(np.linalg.norm(t_true[k]))
        if not (size > 0 and np.isfinite(t_est[k]).all()):
            continue
        A = step_axes(t_true[k])
        err[k] = A @ (t_est[k] - t_true[k]) / size
        if sig is not None and np.isfinite(cov[k]).all():
            sig[k] = np.sqrt(np.clip(np.einsum("ij,jk,ik->i", A, cov[k], A), 0.0, None)) / size
    return err, sig


def lag1(x: np.ndarray) -> float:
    """Lag-1 autocorrelation of a series (its mean removed; NaN pairs skipped); NaN under 3 pairs."""
    x = np.asarray(x, dtype=np.float64)
    a, b = x[:-1], x[1:]
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3:
        return float("nan")
    a, b = a[ok] - a[ok].mean(), b[ok] - b[ok].mean()
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 0 else float("nan")


def ar1_white_equivalent(rms: float, rho: float) -> float:
    """``rms sqrt((1 + rho) / (1 - rho))``: the long-run 1-sigma of an AR(1) error (rho clipped to [0, 0.99])."""
    r = float(np.clip(rho, 0.0, 0.99)) if np.isfinite(rho) else 0.0
    return float(rms * np.sqrt((1.0 + r) / (1.0 - r)))


def axis_figures(errors: list[np.ndarray]) -> dict[str, Any]:
    """RMS, bias, mean lag-1 rho, AR(1) and 10-interval block white equivalents per axis of drives' errors
    (each (N, 3), fractions of the step) -> fractions of the step per axis."""
    pooled = np.concatenate(errors)
    ok = np.isfinite(pooled).all(axis=1)
    rms = np.sqrt(np.mean(pooled[ok] ** 2, axis=0))
    rho = np.array([np.nanmean([lag1(e[:, i]) for e in errors]) for i in range(3)])
    return {
        "rms": [float(x) for x in rms],
        "bias": [float(x) for x in pooled[ok].mean(axis=0)],
        "rho": [float(x) for x in rho],
        "white_ar1": [ar1_white_equivalent(float(rms[i]), float(rho[i])) for i in range(3)],
        "white_block10": [pooled_white_equivalent_sigma([e[:, i] for e in errors], 10) for i in range(3)],
        "intervals": int(ok.sum()),
    }


def configured_sigmas(options: dict[str, Any]) -> tuple[float, ...]:
    """``EstimatorConfig.tracks_rel_sigma`` (along, sideways, vertical) of these estimator options."""
    from dynadepth_core.estimator import EstimatorConfig

    return tuple(EstimatorConfig.from_dict(dict(options)).tracks_rel_sigma)


def suggested(white: list[float], stated: np.ndarray, configured: tuple[float, ...]) -> list[float]:
    """The relative 1-sigmas to configure: the white equivalents less the residuals' part (module doc);
    ``stated`` (N, 3) the 1-sigmas the filter was given."""
    resid = np.sqrt(np.clip(np.nanmedian(stated, axis=0) ** 2 - np.square(configured), 0.0, None))
    return [float(np.sqrt(max(w * w - r * r, 0.0))) for w, r in zip(white, resid)]


def drive_report(bag: Path, checkpoint: str | None, degrade: str, options: dict[str, Any],
                 cache: Path | None) -> tuple[np.ndarray, np.ndarray]:
    """One pass: the vision row's (N, 3) relative errors and stated 1-sigmas on (u, s, w)."""
    from dynadepth_core.evaluation.summary import motion_arrays

    arrays = motion_arrays(run_pass(bag, checkpoint, degrade, options, cache, None))
    if arrays is None:
        raise SystemExit(f"{bag}: no ground-truth odometry to score against")
    est = arrays.est["vision"]
    cov = arrays.cov["vision"]
    err, sig = relative_errors(est[:, :3, 3], arrays.T_gt[:, :3, 3], None if cov is None else cov[:, 3:, 3:])
    if sig is None:
        raise SystemExit(f"{bag}: the vision row has no covariance (is visual_translation tracks?)")
    return err, sig


def _pct(xs: list[float]) -> str:
    return " / ".join(f"{100 * x:.2f}" for x in xs)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_pass_arguments(parser)
    args = parser.parse_args(argv)
    options = estimator_options(args)
    if options.get("visual_translation", "tracks") != "tracks":
        raise SystemExit(f"visual_translation {options['visual_translation']!r}: this benchmark measures the tracks; "
                         "use visual_translation: tracks (the default)")
    configured = configured_sigmas(options)
    print(f"configured relative 1-sigmas along / sideways / vertical: {_pct(list(configured))} % of the step")
    results: dict[str, Any] = {"estimator_options": options, "configured": list(configured), "drives": {},
                               "pooled": {}}
    by_degrade: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {}
    for name, bag in named_bags(args.bag):
        for degrade in args.degrade:
            label = name if degrade == "none" else f"{name}_{degrade}"
            err, sig = drive_report(bag, args.checkpoint, degrade, options, args.cache)
            fig = axis_figures([err])
            fig["stated_median"] = [float(x) for x in np.nanmedian(sig, axis=0)]
            results["drives"][label] = fig
            errs, sigs = by_degrade.setdefault(degrade, ([], []))
            errs.append(err)
            sigs.append(sig)
            print(f"{label}: {fig['intervals']} intervals | RMS {_pct(fig['rms'])} % | bias {_pct(fig['bias'])} % | "
                  f"rho {' / '.join(f'{x:.2f}' for x in fig['rho'])} | white equivalent (AR(1)) "
                  f"{_pct(fig['white_ar1'])} % | stated 1-sigma {_pct(fig['stated_median'])} %", flush=True)
    for degrade, (errs, sigs) in by_degrade.items():
        fig = axis_figures(errs)
        stated = np.concatenate(sigs)
        fig["stated_median"] = [float(x) for x in np.nanmedian(stated, axis=0)]
        fig["suggested"] = suggested(fig["white_ar1"], stated, configured)
        results["pooled"][degrade] = fig
        print(f"pooled over {len(errs)} drive(s), {degrade}: RMS {_pct(fig['rms'])} % | rho "
              f"{' / '.join(f'{x:.2f}' for x in fig['rho'])} | white equivalent AR(1) {_pct(fig['white_ar1'])} %, "
              f"10-interval blocks {_pct(fig['white_block10'])} % | stated 1-sigma {_pct(fig['stated_median'])} % | "
              f"to configure (tracks_rel_sigma) {_pct(fig['suggested'])} %",
              flush=True)
    if args.json:
        write_json_atomic(args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
