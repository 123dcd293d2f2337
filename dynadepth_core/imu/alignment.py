"""Visual-inertial linear alignment: per-frame velocity, gravity and metric scale from a clip.

The idea is VINS-Mono's initialisation (Qin, Li, Shen, TRO 2018, Sec. V-B) and Martinelli's closed
form (IJCV 2014): over a window of N frame intervals the up-to-scale visual motion and the IMU
preintegration of the same intervals determine, by least squares, the IMU velocity at every frame,
gravity and the scale. Written here from the maths, in our frames (DESIGN.md sections 4-5).

Per interval k (frames c_k -> c_k+1), with ``R_k = R_{c_k c_k+1}``, the visual translation
``p̄_k`` (``metric = s p̄``), ``G_k = R_{c_k c_0}`` and ``v_k`` the IMU velocity at t_k in c_k axes,
DESIGN.md section 5 (paper Eq. 4-5) and the velocity delta give (all in c_k axes)

    s p̄_k = c_k + v_k dt - 1/2 G_k g dt^2,      c_k = R_cb alpha_k - (R_k - I) p_cb
    R_cb beta_k = R_k v_k+1 - v_k + G_k g dt

with ``g`` gravity (pointing up) in c_0 axes.

**Errors in variables.** The noisy quantity is the visual translation. Multiplying by
``lam = 1/s`` and solving for ``u_k = lam v_k``, ``h = lam g`` keeps ``p̄_k`` alone on the left:

    p̄_k = lam c_k + u_k dt - 1/2 G_k h dt^2                (visual noise Gamma_p,k)
    0   = lam R_cb beta_k - R_k u_k+1 + u_k - G_k h dt     (IMU noise lam^2 R_cb Sigma_beta R_bc)

which is *linear* in ``x = [u_0..u_N, h, lam]`` and regresses the visual positions on the nearly
noise-free IMU terms. The usual form ``s p̄ = ...`` regresses the IMU on noisy positions: the noise
sits in the regressor of ``s`` and the least-squares scale is attenuated toward 0 (the collapse
measured in issue #18). Each interval's 6 residuals are whitened with their propagated covariance
(the pose net's translation covariance, its rotation covariance through the lever arm, and the
preintegration covariance of ``alpha``, ``beta``).

**Gravity on the sphere.** The linear solution's ``g = h / lam`` is then refined with
``|g| = gravity_norm``: Gauss-Newton on ``(u, lam, dtheta)`` with ``g = gravity_norm n(dtheta)``,
``n`` perturbed in the 2-D tangent plane of the current direction (VINS-Mono refines the same two
degrees of freedom).

**Rotations.** ``R_k`` and ``G_k`` come from the gyro (``R_cb delta_R R_bc``, default
``rotations="imu"``: far more accurate than a pose net over a clip) or from the visual rotations
(``"visual"``; then their covariance enters the weights through the lever arm). Gyro biases are
not estimated: pass bias-corrected preintegration.

**Covariance and conditioning.** ``cov = (A^T W A)^-1 * f`` with ``f = chi^2 / dof`` (and ``f >= 1``
when ``pose_cov`` is given: never more confident than the stated covariances); velocity and scale
covariances are mapped through ``v = u / lam``, ``s = 1 / lam``. ``condition`` is the excitation of
the scale+gravity block: the square root of the smallest eigenvalue of the (residual-scaled)
information of ``[ds/s, dtheta_1, dtheta_2]`` after eliminating the velocities (Schur complement),
i.e. ``1 / condition`` is the worst-case 1-sigma of a combination of relative scale and gravity
direction [rad]. With ``fix_scale`` only the gravity direction enters. ``ok`` requires
``condition >= min_condition`` (default 10: scale known to better than 10 %, gravity to ~6 deg), a
positive scale and finite numbers; constant velocity makes the scale exactly unobservable
(``u, h, lam`` proportional to ``v, g, 1`` fit any scale) and gives ``ok=False``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

from dynadepth_core.imu.errors import ImuError
from dynadepth_core.imu.types import ImuNoise

__all__ = ["AlignmentResult", "AxisScales", "align_axis_scales", "align_visual_inertial", "model_translations",
           "pool_axis_gains"]

GRAVITY_NORM = 9.80665
DEFAULT_REL_TRANS_STD = 0.02  # without pose_cov: visual translation 1-sigma = 2 % of the step (+1 mm)
DEFAULT_ROT_STD = 1e-3  # rad, without pose_cov (only used with rotations="visual")


@dataclass(frozen=True)
class AlignmentResult:
    """Result of :func:`align_visual_inertial` (numpy float64).

    scale: metric = scale * visual (exactly ``fix_scale`` when given).
    g_c0 (3,): gravity in c_0 axes, pointing up, norm ``gravity_norm`` [m/s^2].
    v_ck (N+1, 3): IMU velocity at frame k in c_k axes [m/s] (as ``imu.motion.camera_centric_motion``).
    cov_v_ck (N+1, 3, 3): its covariance [(m/s)^2]; scale_std: 1-sigma of ``scale`` (0 when fixed).
    cov_g_c0 (3, 3): covariance of ``g_c0`` (rank 2: tangent to the sphere).
    condition: excitation of the scale+gravity block (module docstring; larger is better).
    residual_rms: RMS of the whitened residuals (about 1 when the covariances are right).
    scale_linear, g_norm_linear: the linear (pre-sphere) solution's scale and ``|g|`` (diagnostics).
    ok: False when ill-conditioned or inconsistent; reason: why ('' when ok).
    visual_noise_factors (3,) | None: with ``reweight``, the estimated factors on the visual
    translation variance per camera axis (x, y, z) that the returned solution used.
    """

    scale: float
    g_c0: np.ndarray
    v_ck: np.ndarray
    cov_v_ck: np.ndarray
    scale_std: float
    condition: float
    residual_rms: float
    ok: bool
    reason: str
    cov_g_c0: np.ndarray
    scale_linear: float
    g_norm_linear: float
    visual_noise_factors: np.ndarray | None = None


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _tangent_basis(n: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the plane orthogonal to the unit vector ``n``."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b1 = np.cross(n, a)
    b1 /= np.linalg.norm(b1)
    return np.stack([b1, np.cross(n, b1)], axis=1)


def _check(name: str, x: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != shape:
        raise ImuError(f"align_visual_inertial: {name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ImuError(f"align_visual_inertial: {name} contains NaN/inf; drop those intervals first")
    return arr


def _motion_terms(R_vis: np.ndarray, dR: np.ndarray, alpha: np.ndarray, beta: np.ndarray, T_cb: np.ndarray,
                  rotations: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``R_k``, ``G_k = R_{c_k c_0}``, ``c_k`` and ``d_k = R_cb beta_k`` of the module docstring."""
    R_cb, p_cb = T_cb[:3, :3], T_cb[:3, 3]
    R = R_vis if rotations == "visual" else R_cb @ dR @ R_cb.T
    n = R.shape[0]
    G = np.empty((n, 3, 3))
    R_c0_ck = np.eye(3)
    for k in range(n):
        G[k] = R_c0_ck.T
        R_c0_ck = R_c0_ck @ R[k]
    c = np.einsum("ij,nj->ni", R_cb, alpha) - np.einsum("nij,j->ni", R - np.eye(3), p_cb)
    d = np.einsum("ij,nj->ni", R_cb, beta)
    return R, G, c, d


def model_translations(res: AlignmentResult, delta_R: np.ndarray, alpha: np.ndarray, T_cb: np.ndarray,
                       dt: np.ndarray) -> np.ndarray:
    """(N, 3) metric translations ``p_k = c_k + v_k dt - 1/2 G_k g dt^2`` (the visual row of the module
    docstring) at a solve's velocities and gravity, gyro rotations (``rotations="imu"``): the clip's visual
    translations smoothed through the IMU. NaN where the solve is not finite."""
    # with gyro rotations _motion_terms ignores its visual-rotation argument, and beta only enters d (unused)
    _, G, c, _ = _motion_terms(delta_R, delta_R, alpha, np.zeros_like(alpha), T_cb, "imu")
    h = np.asarray(dt, dtype=np.float64)[:, None]
    return c + res.v_ck[:-1] * h - 0.5 * h * h * np.einsum("nij,j->ni", G, res.g_c0)


def _default_pose_cov(p_vis: np.ndarray) -> np.ndarray:
    """(N, 6, 6) visual covariance without ``pose_cov``: 2 % of the step (+1 mm), 1 mrad."""
    n = p_vis.shape[0]
    step = np.linalg.norm(p_vis, axis=1)
    sig = DEFAULT_REL_TRANS_STD * step + 1e-3 * max(float(step.mean()), 1e-6)
    cov_vis = np.zeros((n, 6, 6))
    cov_vis[:, :3, :3] = DEFAULT_ROT_STD**2 * np.eye(3)
    cov_vis[:, 3:, 3:] = (sig**2)[:, None, None] * np.eye(3)
    return cov_vis


def _default_imu_cov(dt: np.ndarray, noise: ImuNoise) -> np.ndarray:
    """(N, 6, 6) covariance of [alpha, beta] from white accelerometer noise over each interval."""
    q = noise.accel_noise**2
    out = np.zeros((dt.shape[0], 6, 6))
    eye = np.eye(3)
    for k, t in enumerate(dt):
        out[k, :3, :3] = q * t**3 / 3.0 * eye
        out[k, :3, 3:] = out[k, 3:, :3] = q * t**2 / 2.0 * eye
        out[k, 3:, 3:] = q * t * eye
    return out


def _imu_cov_camera(dt: np.ndarray, imu_cov: np.ndarray | None, imu_noise: ImuNoise | None,
                    R_cb: np.ndarray) -> np.ndarray:
    """(N, 6, 6) covariance of ``[R_cb alpha, R_cb beta]`` (camera axes) from ``imu_cov`` (N, 9, 9) or,
    without it, white accelerometer noise of ``imu_noise``."""
    n = dt.shape[0]
    cov_ab = (_default_imu_cov(dt, imu_noise or ImuNoise()) if imu_cov is None
              else _check("imu_cov", imu_cov, (n, 9, 9))[:, 3:, 3:])
    Rcb6 = np.zeros((6, 6))
    Rcb6[:3, :3] = Rcb6[3:, 3:] = R_cb
    return np.einsum("ij,njk,lk->nil", Rcb6, cov_ab, Rcb6)


class _Problem:
    """Residual model of the module docstring; unknowns ``[u_0..u_N (3 each), h|dtheta, lam]``."""

    def __init__(self, p_vis: np.ndarray, c: np.ndarray, d: np.ndarray, R: np.ndarray, G: np.ndarray,
                 dt: np.ndarray, whiten: np.ndarray) -> None:
        self.p_vis, self.c, self.d, self.R, self.G, self.dt, self.whiten = p_vis, c, d, R, G, dt, whiten
        self.n = dt.shape[0]

    def system(self, lam: float, g_part: np.ndarray, sphere: np.ndarray | None,
               fix_lam: bool) -> tuple[np.ndarray, np.ndarray]:
        """Whitened Jacobian ``A`` and residual ``r`` (model minus measurement).

        Linear mode (``sphere`` None): the gravity unknown is ``h`` (3); the model is linear and ``r``
        is evaluated at ``u = 0, h = 0`` (and ``lam = 0`` when it is free), so ``A x = -r`` solves it.
        Sphere mode: ``sphere`` (3, 2) is ``gravity_norm`` times a tangent basis at ``g_part`` (the
        current gravity), the gravity unknown is ``dtheta`` (2, rad) and ``h = lam g``; ``r`` is
        not filled (use :func:`_residual`).
        """
        n = self.n
        nu = 3 * (n + 1)
        ng = 3 if sphere is None else 2
        ncol = nu + ng + (0 if fix_lam else 1)
        A = np.zeros((n, 6, ncol))
        r = np.zeros((n, 6))
        dt = self.dt[:, None, None]
        ks = np.arange(n)
        for j in range(3):  # u_k and u_k+1 columns, three components each
            A[ks, j, 3 * ks + j] = self.dt
            A[ks, 3 + j, 3 * ks + j] = -1.0
            A[ks, 3:6, 3 * ks + 3 + j] = self.R[:, :, j]
        Gg = self.G if sphere is None else self.G @ sphere * lam  # (n, 3, ng)
        A[:, 0:3, nu:nu + ng] = -0.5 * dt * dt * Gg
        A[:, 3:6, nu:nu + ng] = dt * Gg
        if fix_lam:
            r[:, 0:3] = lam * self.c - self.p_vis
            r[:, 3:6] = -lam * self.d
        else:
            Gg0 = np.zeros((n, 3)) if sphere is None else np.einsum("nij,j->ni", self.G, g_part)
            A[:, 0:3, -1] = self.c - 0.5 * self.dt[:, None] ** 2 * Gg0
            A[:, 3:6, -1] = -self.d + self.dt[:, None] * Gg0
            r[:, 0:3] = -self.p_vis
        A = np.einsum("nij,njc->nic", self.whiten, A).reshape(6 * n, ncol)
        r = np.einsum("nij,nj->ni", self.whiten, r).reshape(6 * n)
        return A, r


# Normal equations are solved after scaling every column to unit norm (Jacobi equilibration), which
# removes the unit mismatch between velocity, gravity and scale columns; their condition number is
# then the square of the scaled A's. Up to this bound (a relative accuracy of ~1e-16 * bound, i.e.
# better than 1e-6) Cholesky of A^T A is used, above it (near rank deficiency: constant velocity)
# the SVD. On the ~360 x 190 system of a 2 s window at 30 Hz this is ~0.7 ms against ~6-8 ms
# for the SVD on the 2-core benchmark machine (docs/PERFORMANCE.md).
_NORMAL_EQ_MAX_COND = 1e10


def _cholesky_scaled(M: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Cholesky factor of the unit-diagonal scaling ``D M D`` and ``D``, or None when ``M`` is
    singular or its scaled condition number exceeds ``_NORMAL_EQ_MAX_COND`` (checked cheaply on the
    factor's diagonal, a lower bound of the condition's square root)."""
    diag = np.diag(M)
    if not (np.isfinite(diag).all() and (diag > 0).all()):
        return None
    d = 1.0 / np.sqrt(diag)
    try:
        L = np.linalg.cholesky((M * d[:, None]) * d[None, :])
    except np.linalg.LinAlgError:
        return None
    ld = np.abs(np.diag(L))
    if not ld.min() > 0 or (ld.max() / ld.min()) ** 2 > _NORMAL_EQ_MAX_COND:
        return None
    return L, d


def _cho_solve(factor: tuple[np.ndarray, np.ndarray], B: np.ndarray) -> np.ndarray:
    L, d = factor
    rhs = B * (d[:, None] if B.ndim == 2 else d)
    y = solve_triangular(L, rhs, lower=True, check_finite=False)
    x = solve_triangular(L.T, y, lower=False, check_finite=False)
    return x * (d[:, None] if B.ndim == 2 else d)


def _solve(A: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Least-squares ``A x = -r``: normal equations when well conditioned, else the SVD (min-norm
    when rank deficient)."""
    factor = _cholesky_scaled(A.T @ A)
    if factor is not None:
        return _cho_solve(factor, -(A.T @ r))
    return np.linalg.lstsq(A, -r, rcond=None)[0]


def _inverse_psd(M: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric PSD matrix: Cholesky when well conditioned, else the eigen-decomposition
    with the near-null eigenvalues floored (so the inverse is huge, not infinite, in those directions)."""
    M = 0.5 * (M + M.T)
    factor = _cholesky_scaled(M)
    if factor is not None:
        inv = _cho_solve(factor, np.eye(M.shape[0]))
        return 0.5 * (inv + inv.T)
    w, V = np.linalg.eigh(M)
    floor = max(float(w.max()), 1e-300) * 1e-14
    return (V / np.maximum(w, floor)) @ V.T


def align_visual_inertial(
    R_ck_ck1: np.ndarray,
    p_ck_ck1: np.ndarray,
    delta_R: np.ndarray,
    alpha: np.ndarray,
    beta: np.ndarray,
    dt: np.ndarray,
    T_cb: np.ndarray,
    pose_cov: np.ndarray | None = None,
    fix_scale: float | None = None,
    gravity_norm: float = GRAVITY_NORM,
    min_condition: float = 10.0,
    imu_cov: np.ndarray | None = None,
    imu_noise: ImuNoise | None = None,
    rotations: str = "imu",
    iterations: int = 8,
    reweight: int = 0,
) -> AlignmentResult:
    """Solve velocities, gravity and scale of a clip of N intervals (module docstring).

    Args:
        R_ck_ck1 (N,3,3), p_ck_ck1 (N,3): visual relative poses of c_k+1 in c_k (translation up to
            scale: metric = scale * p_ck_ck1).
        delta_R (N,3,3), alpha (N,3), beta (N,3), dt (N,) [s]: preintegration of each interval
            (``imu.preintegrate_interval``; body frame, biases removed).
        T_cb (4,4): IMU -> camera extrinsics.
        pose_cov (N,6,6) | None: covariance of ``[Log R, p]`` of the visual poses [rad^2, m^2 in
            visual units]; None: 2 % of the step (+1 mm) on translation, 1 mrad on rotation.
        fix_scale: known scale (e.g. 1.0 for a metric pose net); None estimates it.
        gravity_norm [m/s^2]; min_condition: ``ok`` threshold on ``condition``.
        imu_cov (N,9,9) | None: ``Preintegration.cov`` ([dphi, dalpha, dbeta]); None: white
            accelerometer noise of ``imu_noise`` (default ``ImuNoise()``).
        rotations: ``"imu"`` (gyro, default) or ``"visual"`` for ``R_k`` and the chain ``G_k``.
        iterations: Gauss-Newton iterations of the refinement on the gravity sphere.
        reweight: rounds of variance-component estimation of the visual translation noise per
            camera axis (0: trust ``pose_cov`` as given). Each round solves, takes the mean square
            of the unwhitened visual residuals per axis over the mean stated variance, scales
            ``pose_cov``'s translation block by those factors (clipped to [1e-4, 1e4]) and solves
            again; the factors are in ``visual_noise_factors``. For a pose net whose stated
            covariance is not calibrated (the ``imu`` mode has no sensor reference to calibrate it).
    """
    if not (isinstance(dt, np.ndarray) or hasattr(dt, "__len__")):
        raise ImuError("align_visual_inertial: dt must be an array (N,) of interval lengths [s]")
    dt = np.asarray(dt, dtype=np.float64).reshape(-1)
    n = dt.shape[0]
    if n < 2:
        raise ImuError(f"align_visual_inertial needs at least 2 intervals (3 frames), got {n}")
    if not (np.isfinite(dt).all() and (dt > 0).all()):
        raise ImuError("align_visual_inertial: every dt must be a positive finite interval length [s]")
    R_vis = _check("R_ck_ck1", R_ck_ck1, (n, 3, 3))
    p_vis = _check("p_ck_ck1", p_ck_ck1, (n, 3))
    dR = _check("delta_R", delta_R, (n, 3, 3))
    alpha = _check("alpha", alpha, (n, 3))
    beta = _check("beta", beta, (n, 3))
    T_cb = _check("T_cb", T_cb, (4, 4))
    if rotations not in ("imu", "visual"):
        raise ImuError(f"align_visual_inertial: rotations must be 'imu' or 'visual', got {rotations!r}")
    if fix_scale is not None and not (math.isfinite(fix_scale) and fix_scale > 0):
        raise ImuError(f"align_visual_inertial: fix_scale must be a positive scale, got {fix_scale}")
    if not (isinstance(reweight, int) and reweight >= 0):
        raise ImuError(f"align_visual_inertial: reweight must be an integer >= 0, got {reweight!r}")
    R_cb, p_cb = T_cb[:3, :3], T_cb[:3, 3]
    R, G, c, d = _motion_terms(R_vis, dR, alpha, beta, T_cb, rotations)

    # Covariances of the 6 residuals of each interval (visual units; IMU terms scaled by lam^2 below).
    cov_vis = _default_pose_cov(p_vis) if pose_cov is None else _check("pose_cov", pose_cov, (n, 6, 6))
    if reweight:
        return _reweighted(R_vis, p_vis, dR, alpha, beta, dt, T_cb, cov_vis,
                           _Problem(p_vis, c, d, R, G, dt, np.empty((n, 6, 6))), reweight,
                           dict(fix_scale=fix_scale, gravity_norm=gravity_norm, min_condition=min_condition,
                                imu_cov=imu_cov, imu_noise=imu_noise, rotations=rotations, iterations=iterations))
    cov_imu = _imu_cov_camera(dt, imu_cov, imu_noise, R_cb)

    def whitening(lam: float) -> np.ndarray:
        S = lam * lam * cov_imu
        S[:, :3, :3] += cov_vis[:, 3:, 3:]
        if rotations == "visual":
            # lever arm: -(R_k - I) p_cb with R_k -> R_k Exp(dtheta) moves by R_k [p_cb]x dtheta
            J = lam * R @ _skew(p_cb)
            S[:, :3, :3] += J @ cov_vis[:, :3, :3] @ J.transpose(0, 2, 1)
        S = 0.5 * (S + S.transpose(0, 2, 1)) + 1e-18 * np.eye(6)
        try:
            L = np.linalg.cholesky(S)
        except np.linalg.LinAlgError as err:
            raise ImuError(
                "align_visual_inertial: an interval has a non positive-definite covariance; "
                "pass symmetric positive-definite pose_cov (N, 6, 6) / imu_cov (N, 9, 9)"
            ) from err
        return np.linalg.inv(L)

    fix_lam = fix_scale is not None
    lam = 1.0 / fix_scale if fix_scale is not None else 1.0
    # 1) Linear solution (h free); one reweighting with the estimated lam for the IMU weights.
    prob = _Problem(p_vis, c, d, R, G, dt, whitening(lam))
    nu = 3 * (n + 1)
    for _ in range(2):
        A, r = prob.system(lam, np.zeros(3), None, fix_lam)
        x = _solve(A, r)
        if not fix_lam and x[-1] > 0:
            lam = float(x[-1])
            prob.whiten = whitening(lam)
    h = x[nu:nu + 3]
    lam_lin = lam if fix_lam else float(x[-1])
    scale_linear = 1.0 / lam_lin if lam_lin != 0 else float("inf")
    g_lin = h / lam_lin if lam_lin > 0 else h
    g_norm_linear = float(np.linalg.norm(g_lin))
    reasons: list[str] = []
    if not fix_lam and not lam_lin > 0:
        reasons.append(f"linear scale solution is not positive (1/scale = {lam_lin:.3g}): no usable excitation")
        lam = 1.0
    g = g_lin / g_norm_linear * gravity_norm if g_norm_linear > 1e-9 else np.array([0.0, -gravity_norm, 0.0])
    u = x[:nu].reshape(n + 1, 3)

    # 2) Gauss-Newton on the sphere |g| = gravity_norm.
    for _ in range(iterations):
        B = _tangent_basis(g / gravity_norm)
        A, _ = prob.system(lam, g, gravity_norm * B, fix_lam)
        step = _solve(A, _residual(prob, u, g, lam))
        du, dth = step[:nu], step[nu:nu + 2]
        u = u + du.reshape(n + 1, 3)
        if not fix_lam:
            lam_new = lam + float(step[-1])
            if lam_new <= 0:
                reasons.append("scale refinement left the positive half-line: scale unobservable")
                break
            lam = lam_new
        g_new = g + gravity_norm * (B @ dth)  # dtheta in rad (the Jacobian used gravity_norm * B)
        g = g_new / np.linalg.norm(g_new) * gravity_norm
        prob.whiten = whitening(lam)
        if np.abs(step).max() < 1e-12 * (1.0 + np.abs(u).max()):
            break

    # 3) Covariance at the solution (sphere parametrisation).
    B = _tangent_basis(g / gravity_norm)
    A, _ = prob.system(lam, g, gravity_norm * B, fix_lam)
    res = _residual(prob, u, g, lam)
    dof = max(A.shape[0] - A.shape[1], 1)
    chi2 = float(res @ res)
    factor = chi2 / dof
    if pose_cov is not None:
        factor = max(factor, 1.0)
    M = A.T @ A
    cov = _inverse_psd(M)
    cov = cov * factor
    v = u / lam
    cov_v = np.empty((n + 1, 3, 3))
    for k in range(n + 1):
        J = np.zeros((3, A.shape[1]))
        J[:, 3 * k:3 * k + 3] = np.eye(3) / lam
        if not fix_lam:
            J[:, -1] = -u[k] / (lam * lam)
        cov_v[k] = J @ cov @ J.T
    Jg = np.zeros((3, A.shape[1]))
    Jg[:, nu:nu + 2] = gravity_norm * B
    cov_g = Jg @ cov @ Jg.T
    scale = 1.0 / lam
    scale_std = 0.0 if fix_lam else math.sqrt(max(float(cov[-1, -1]), 0.0)) / (lam * lam)

    # Excitation: information of [dtheta (2), dlam/lam] after eliminating the velocities.
    info = M / factor
    Muu, Mub, Mbb = info[:nu, :nu], info[:nu, nu:], info[nu:, nu:]
    Muu_inv = _inverse_psd(Muu)
    schur = Mbb - Mub.T @ Muu_inv @ Mub
    if not fix_lam:
        D = np.ones(schur.shape[0])
        D[-1] = lam  # coordinates d(lam)/lam = -ds/s (relative scale): information D I D
        schur = schur * np.outer(D, D)
    w = np.linalg.eigvalsh(0.5 * (schur + schur.T))
    condition = math.sqrt(max(float(w.min()), 0.0))

    finite = all(np.isfinite(a).all() for a in (v, cov_v, g, cov_g)) and math.isfinite(scale)
    if not finite:
        reasons.append("non-finite solution")
    if condition < min_condition:
        what = "scale and gravity" if not fix_lam else "gravity"
        reasons.append(
            f"ill-conditioned: condition {condition:.3g} < min_condition {min_condition:g} (worst 1-sigma of "
            f"{what} {1.0 / max(condition, 1e-300):.3g}; not enough excitation, e.g. constant velocity makes "
            "the scale unobservable): use a longer window, more motion, or fix_scale"
        )
    return AlignmentResult(
        scale=float(scale), g_c0=g, v_ck=v, cov_v_ck=0.5 * (cov_v + cov_v.transpose(0, 2, 1)),
        scale_std=float(scale_std), condition=float(condition),
        residual_rms=math.sqrt(chi2 / max(res.shape[0], 1)), ok=not reasons, reason="; ".join(reasons),
        cov_g_c0=0.5 * (cov_g + cov_g.T), scale_linear=float(scale_linear), g_norm_linear=g_norm_linear,
    )


def _reweighted(R_vis: np.ndarray, p_vis: np.ndarray, dR: np.ndarray, alpha: np.ndarray, beta: np.ndarray,
                dt: np.ndarray, T_cb: np.ndarray, cov_vis: np.ndarray, prob: _Problem, rounds: int,
                kw: dict) -> AlignmentResult:
    """``align_visual_inertial(..., reweight=rounds)``: variance components of the visual translation
    per camera axis (Helmert's estimation in its simplest, per-axis-mean form), then the solve."""
    cov = cov_vis.copy()
    total = np.ones(3)
    res = align_visual_inertial(R_vis, p_vis, dR, alpha, beta, dt, T_cb, pose_cov=cov, **kw)
    for _ in range(rounds):
        lam = 1.0 / res.scale if res.scale > 0 and math.isfinite(res.scale) else 1.0
        e_a, _ = _raw_residuals(prob, lam * res.v_ck, res.g_c0, lam)
        stated = np.mean(np.diagonal(cov[:, 3:, 3:], axis1=1, axis2=2), axis=0)
        f = np.clip(np.mean(e_a * e_a, axis=0) / stated, 1e-4, 1e4)
        if not np.isfinite(f).all():
            break
        D = np.sqrt(f)
        cov[:, 3:, 3:] = cov[:, 3:, 3:] * np.outer(D, D)
        total = total * f
        res = align_visual_inertial(R_vis, p_vis, dR, alpha, beta, dt, T_cb, pose_cov=cov, **kw)
    return dataclasses.replace(res, visual_noise_factors=total)


def _raw_residuals(prob: _Problem, u: np.ndarray, g: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Unwhitened residuals (N, 3) of the visual (``e_a``) and velocity-delta (``e_b``) rows at velocities
    ``u = lam v`` (N+1,3), gravity ``g`` (3,), ``lam``."""
    dt = prob.dt[:, None]
    Gg = lam * np.einsum("nij,j->ni", prob.G, g)
    e_a = lam * prob.c + u[:-1] * dt - 0.5 * dt * dt * Gg - prob.p_vis
    e_b = np.einsum("nij,nj->ni", prob.R, u[1:]) - u[:-1] + dt * Gg - lam * prob.d
    return e_a, e_b


def _residual(prob: _Problem, u: np.ndarray, g: np.ndarray, lam: float) -> np.ndarray:
    """Whitened residuals (6N,) at velocities ``u = lam v`` (N+1,3), gravity ``g`` (3,), ``lam``."""
    e_a, e_b = _raw_residuals(prob, u, g, lam)
    return np.einsum("nij,nj->ni", prob.whiten, np.concatenate([e_a, e_b], 1)).reshape(-1)


# ---------------------------------------------------------------------------------------------------
# Per-axis scale (the pose net's anisotropy)


@dataclass(frozen=True)
class AxisScales:
    """Result of :func:`align_axis_scales` (numpy float64).

    scales (3,): metric = scales * visual per camera axis (x right, y down, z forward).
    cov_log (3, 3): covariance of ``log(scales)``; residual_rms: RMS of the whitened residuals.
    ok: False when the solve failed (non-positive or non-finite scales); reason: why ('' when ok).
    """

    scales: np.ndarray
    cov_log: np.ndarray
    residual_rms: float
    ok: bool
    reason: str


def align_axis_scales(
    R_ck_ck1: np.ndarray,
    p_ck_ck1: np.ndarray,
    delta_R: np.ndarray,
    alpha: np.ndarray,
    beta: np.ndarray,
    dt: np.ndarray,
    T_cb: np.ndarray,
    start: AlignmentResult,
    pose_cov: np.ndarray | None = None,
    imu_cov: np.ndarray | None = None,
    imu_noise: ImuNoise | None = None,
    gravity_norm: float = GRAVITY_NORM,
    iterations: int = 10,
) -> AxisScales:
    """One scale per camera axis instead of one for the clip, from the isotropic solution ``start``.

    Why: a pose net can be right sideways and wrong along the track (measured on the drone drives,
    issue #18: forward 1.3x the truth at a sideways slope of 1.0). The IMU observes scale only where
    the velocity changes (the drone's weave sideways, its surge forward), so one clip scale is set by
    the best-excited axis and the others inherit its ratio. Here ``p̄_k = diag(lam) m_k`` with
    ``m_k = c_k + v_k dt - 1/2 G_k g dt^2`` (metric, module docstring) and the velocity-delta rows as
    before; unknowns ``[v_0..v_N, dtheta (2), lam (3)]``, Gauss-Newton from ``start`` (the visual
    positions stay the measurement: no errors-in-variables attenuation). ``cov_log`` follows the
    stated covariances, inflated by ``chi^2 / dof`` when above 1. Inputs as
    :func:`align_visual_inertial` (``rotations="imu"``); ``pose_cov`` the covariance ``start`` used.
    """
    dt = np.asarray(dt, dtype=np.float64).reshape(-1)
    n = dt.shape[0]
    p_vis = _check("p_ck_ck1", p_ck_ck1, (n, 3))
    dR = _check("delta_R", delta_R, (n, 3, 3))
    R_cb = _check("T_cb", T_cb, (4, 4))[:3, :3]
    R, G, c, d = _motion_terms(_check("R_ck_ck1", R_ck_ck1, (n, 3, 3)), dR, _check("alpha", alpha, (n, 3)),
                               _check("beta", beta, (n, 3)), T_cb, "imu")
    cov_vis = _default_pose_cov(p_vis) if pose_cov is None else _check("pose_cov", pose_cov, (n, 6, 6))
    cov_imu = _imu_cov_camera(dt, imu_cov, imu_noise, R_cb)
    if not (start.scale > 0 and math.isfinite(start.scale)):
        return AxisScales(np.full(3, np.nan), np.full((3, 3), np.nan), float("nan"), False,
                          "the isotropic start has no positive scale")
    v = start.v_ck.copy()
    g = start.g_c0.copy()
    lam = np.full(3, 1.0 / start.scale)
    nu = 3 * (n + 1)
    ks = np.arange(n)
    dtc = dt[:, None]

    def system(v: np.ndarray, g: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Gg = np.einsum("nij,j->ni", G, g)
        m = c + v[:-1] * dtc - 0.5 * dtc * dtc * Gg
        e_a = lam * m - p_vis
        e_b = np.einsum("nij,nj->ni", R, v[1:]) - v[:-1] + dtc * Gg - d
        L = np.diag(lam)
        S = np.zeros((n, 6, 6))
        S[:, :3, :3] = L @ cov_imu[:, :3, :3] @ L + cov_vis[:, 3:, 3:]
        S[:, :3, 3:] = L @ cov_imu[:, :3, 3:]
        S[:, 3:, :3] = cov_imu[:, 3:, :3] @ L
        S[:, 3:, 3:] = cov_imu[:, 3:, 3:]
        S = 0.5 * (S + S.transpose(0, 2, 1)) + 1e-18 * np.eye(6)
        W = np.linalg.inv(np.linalg.cholesky(S))
        B = gravity_norm * _tangent_basis(g / gravity_norm)
        A = np.zeros((n, 6, nu + 5))
        for j in range(3):
            A[ks, j, 3 * ks + j] = dt * lam[j]
            A[ks, 3 + j, 3 * ks + j] = -1.0
            A[ks, 3:6, 3 * ks + 3 + j] = R[:, :, j]
            A[ks, j, nu + 2 + j] = m[:, j]
        GB = G @ B  # (n, 3, 2)
        A[:, 0:3, nu:nu + 2] = -0.5 * dt[:, None, None] ** 2 * lam[None, :, None] * GB
        A[:, 3:6, nu:nu + 2] = dt[:, None, None] * GB
        A = np.einsum("nij,njc->nic", W, A).reshape(6 * n, nu + 5)
        r = np.einsum("nij,nj->ni", W, np.concatenate([e_a, e_b], 1)).reshape(6 * n)
        return A, r

    for _ in range(iterations):
        A, r = system(v, g, lam)
        step = _solve(A, r)
        v = v + step[:nu].reshape(n + 1, 3)
        lam = lam + step[nu + 2:]
        g_new = g + gravity_norm * (_tangent_basis(g / gravity_norm) @ step[nu:nu + 2])
        g = g_new / np.linalg.norm(g_new) * gravity_norm
        if not (np.isfinite(lam).all() and (lam > 0).all()):
            return AxisScales(np.full(3, np.nan), np.full((3, 3), np.nan), float("nan"), False,
                              "a per-axis scale left the positive half-line: that axis is unobservable here")
        if np.abs(step).max() < 1e-12 * (1.0 + np.abs(v).max()):
            break
    A, r = system(v, g, lam)
    dof = max(A.shape[0] - A.shape[1], 1)
    factor = max(float(r @ r) / dof, 1.0)
    cov_lam = _inverse_psd(A.T @ A)[nu + 2:, nu + 2:] * factor
    J = np.diag(1.0 / lam)  # log s = -log lam: the sign does not change the covariance
    cov_log = J @ cov_lam @ J
    return AxisScales(1.0 / lam, 0.5 * (cov_log + cov_log.T), math.sqrt(float(r @ r) / r.shape[0]), True, "")


def pool_axis_gains(estimates: list[AxisScales], max_log_ratio: float = 1.0) -> tuple[np.ndarray, int]:
    """The pose net's anisotropy pooled over windows: gains (3,) with geometric mean 1 such that
    ``gains * visual`` has one scale on every axis, and the number of windows used.

    Each good window's ``log(scales)`` minus its mean over the axes (the shape, rank 2) enters an
    information-weighted mean (pseudo-inverse of the shape's covariance); windows whose shape is more
    than ``max_log_ratio`` from zero on an axis are left out (a poorly excited window). No window: ones.
    """
    P = np.eye(3) - np.full((3, 3), 1.0 / 3.0)
    info = np.zeros((3, 3))
    vec = np.zeros(3)
    used = 0
    for e in estimates:
        if not (e.ok and np.isfinite(e.scales).all() and np.isfinite(e.cov_log).all()):
            continue
        shape = P @ np.log(e.scales)
        if np.abs(shape).max() > max_log_ratio:
            continue
        W = np.linalg.pinv(P @ e.cov_log @ P, rcond=1e-10, hermitian=True)
        info += W
        vec += W @ shape
        used += 1
    if used == 0:
        return np.ones(3), 0
    shape = P @ (np.linalg.pinv(info, rcond=1e-10, hermitian=True) @ vec)
    return np.exp(shape), used
