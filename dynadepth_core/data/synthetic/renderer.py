"""Vectorised analytic ray casting of a :class:`~.world.Scene` in torch (float32, CPU).

Why ray casting (see docs/SYNTHETIC.md): the scene is a few hundred analytic primitives, so exact
ray/primitive intersections give exact metric depth (no z-buffer quantisation, no mesh
tessellation), need no OpenGL context on a headless 2-core machine, and are deterministic across
machines (no driver). The cost is kept down by

* one ray per supersample with the camera centre as the common origin, so the slab terms
  ``(bound - origin) / direction`` are outer products;
* per *column strip* culling: a strip of the supersampled image only sees primitives whose
  footprint (an xy box) falls inside the strip's azimuth wedge, a handful out of hundreds;
* pre-filtered procedural textures (:mod:`.textures`), so 2 x 2 supersampling suffices.

Ray directions are ``R_wc K^-1 [u, v, 1]``; with a unit third component the ray parameter *is*
the z-depth in the camera frame. A pixel's depth is the harmonic mean of its supersamples' depths
(exact at the pixel centre for a plane, because 1/z is affine in the pixel coordinates) when they
all hit the same face of the same primitive, else NaN; sky is NaN (at infinity).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dynadepth_core.data.synthetic.errors import SynthError
from dynadepth_core.data.synthetic.shading import Shader
from dynadepth_core.data.synthetic.world import PrimitiveSet, Scene

KIND_SKY, KIND_GROUND, KIND_BOX, KIND_CYL, KIND_SPH = 0, 1, 2, 3, 4
_INF = float("inf")
_EPS_T = 1e-3


@dataclass
class Hits:
    """Per-ray hit records (R rays): ``t (R,)`` ray parameter (= camera z-depth, inf for sky),
    ``kind (R,)`` int64, ``index (R,)`` int64 primitive index within its kind, ``face (R,)`` int64
    (box face 0..5 as -x,+x,-y,+y,-z,+z; 0 otherwise)."""

    t: torch.Tensor
    kind: torch.Tensor
    index: torch.Tensor
    face: torch.Tensor


def _xy_aabb(kind: int, geom: torch.Tensor) -> torch.Tensor:
    """xy footprints (N, 4) [xmin, xmax, ymin, ymax] of a primitive kind's geometry rows."""
    if kind == KIND_BOX:
        return geom[:, :4]
    if kind == KIND_CYL:
        r = geom[:, 2]
        return torch.stack((geom[:, 0] - r, geom[:, 0] + r, geom[:, 1] - r, geom[:, 1] + r), 1)
    r = geom[:, 3]
    return torch.stack((geom[:, 0] - r, geom[:, 0] + r, geom[:, 1] - r, geom[:, 1] + r), 1)


def _wedge_cull(
    aabb: torch.Tensor, o: torch.Tensor, heading: float, az_lo: torch.Tensor, az_hi: torch.Tensor, max_dist: float
) -> torch.Tensor:
    """Which footprints (N,) intersect each strip's azimuth wedge ``[az_lo, az_hi]`` (S,) -> (S, N) bool.

    Azimuths are relative to ``heading``; footprints behind the camera or farther than ``max_dist``
    are dropped; a footprint containing the camera is kept everywhere (conservative).
    """
    cx = torch.stack((aabb[:, 0], aabb[:, 1], aabb[:, 0], aabb[:, 1]), 1) - o[0]
    cy = torch.stack((aabb[:, 2], aabb[:, 2], aabb[:, 3], aabb[:, 3]), 1) - o[1]
    ch, sh = float(np.cos(heading)), float(np.sin(heading))
    fwd = cx * ch + cy * sh
    lat = -cx * sh + cy * ch
    az = torch.atan2(lat, fwd)
    lo, hi = az.amin(1), az.amax(1)
    inside = (aabb[:, 0] <= o[0]) & (o[0] <= aabb[:, 1]) & (aabb[:, 2] <= o[1]) & (o[1] <= aabb[:, 3])
    near_x = torch.clamp(o[0], aabb[:, 0], aabb[:, 1]) - o[0]
    near_y = torch.clamp(o[1], aabb[:, 2], aabb[:, 3]) - o[1]
    keep = (fwd.amax(1) > 0) & (near_x**2 + near_y**2 < max_dist**2)
    overlap = (lo[None, :] <= az_hi[:, None]) & (hi[None, :] >= az_lo[:, None])
    return (overlap & keep[None, :]) | inside[None, :]


def _hit_boxes(o: torch.Tensor, d: torch.Tensor, geom: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest entry ``t (R,)`` and box index ``(R,)`` of rays ``d (R, 3)`` from ``o (3,)``."""
    inv = 1.0 / d
    lo = geom[:, 0::2] - o  # (N, 3): xmin, ymin, zmin
    hi = geom[:, 1::2] - o
    t0 = inv[:, None, :] * lo[None]
    t1 = inv[:, None, :] * hi[None]
    t_near = torch.minimum(t0, t1).amax(-1)
    t_far = torch.maximum(t0, t1).amin(-1)
    hit = (t_near <= t_far) & (t_near > _EPS_T)
    t = torch.where(hit, t_near, _INF)
    return t.min(1)


def _hit_cylinders(o: torch.Tensor, d: torch.Tensor, geom: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest hit of vertical cylinders ``[cx, cy, r, zmin, zmax]`` (side surface only)."""
    ox = o[0] - geom[:, 0]
    oy = o[1] - geom[:, 1]
    dx, dy = d[:, 0:1], d[:, 1:2]
    a = dx * dx + dy * dy
    b = dx * ox + dy * oy  # half of the usual b
    c = ox * ox + oy * oy - geom[:, 2] ** 2
    disc = b * b - a * c
    t = (-b - torch.sqrt(disc.clamp(min=0.0))) / a
    z = o[2] + t * d[:, 2:3]
    hit = (disc > 0) & (t > _EPS_T) & (z >= geom[:, 3]) & (z <= geom[:, 4])
    return torch.where(hit, t, _INF).min(1)


def _hit_spheres(o: torch.Tensor, d: torch.Tensor, geom: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest hit of spheres ``[cx, cy, cz, r]``."""
    oc = o - geom[:, :3]  # (N, 3)
    a = (d * d).sum(1, keepdim=True)
    b = d @ oc.T
    c = (oc * oc).sum(1) - geom[:, 3] ** 2
    disc = b * b - a * c
    t = (-b - torch.sqrt(disc.clamp(min=0.0))) / a
    hit = (disc > 0) & (t > _EPS_T)
    return torch.where(hit, t, _INF).min(1)


_HITTERS = {KIND_BOX: _hit_boxes, KIND_CYL: _hit_cylinders, KIND_SPH: _hit_spheres}


class Renderer:
    """Render RGB + GT depth of a scene from camera poses.

    Args:
        scene: the street (:func:`~.world.generate_scene`).
        K: intrinsics (3, 3) at the output size; width, height: output size [px].
        supersample: supersamples per pixel and axis (2 -> 4 rays per pixel).
        strip_px: width of a culling strip in supersampled pixels.
        max_dist_m: primitives farther than this are not drawn [m].
    """

    def __init__(
        self,
        scene: Scene,
        K: np.ndarray,
        width: int,
        height: int,
        supersample: int = 2,
        strip_px: int = 32,
        max_dist_m: float = 400.0,
    ) -> None:
        if width < 8 or height < 8:
            raise SynthError(f"image size {width}x{height} too small: use at least 8x8 pixels")
        if supersample < 1:
            raise SynthError(f"supersample must be >= 1, got {supersample}")
        self.scene, self.width, self.height, self.ss = scene, width, height, supersample
        self.max_dist = max_dist_m
        self.fx_ss = float(K[0, 0]) * supersample
        s = supersample
        sub = (torch.arange(s, dtype=torch.float64) + 0.5) / s - 0.5
        u = (torch.arange(width, dtype=torch.float64)[:, None] + sub[None, :]).reshape(-1)  # (W*s,)
        v = (torch.arange(height, dtype=torch.float64)[:, None] + sub[None, :]).reshape(-1)  # (H*s,)
        xn = (u - float(K[0, 2])) / float(K[0, 0])
        yn = (v - float(K[1, 2])) / float(K[1, 1])
        self.Hs, self.Ws = height * s, width * s
        # Rays grouped by strip: strip j holds columns [j*strip, (j+1)*strip) of all rows.
        self.strip = max(1, min(strip_px, self.Ws))
        self.n_strips = (self.Ws + self.strip - 1) // self.strip
        grid_x = xn[None, :].expand(self.Hs, self.Ws)
        grid_y = yn[:, None].expand(self.Hs, self.Ws)
        self.dirs_c = torch.stack((grid_x, grid_y, torch.ones_like(grid_x)), -1).to(torch.float32)  # (Hs, Ws, 3)
        self.shader = Shader(scene)

    def primitives_at(self, t_s: float) -> dict[int, PrimitiveSet]:
        """Primitive sets with moving ones advanced to time ``t_s`` [s]."""
        out: dict[int, PrimitiveSet] = {}
        for kind, ps in (
            (KIND_BOX, self.scene.boxes),
            (KIND_CYL, self.scene.cylinders),
            (KIND_SPH, self.scene.spheres),
        ):
            geom = ps.geom
            if kind == KIND_BOX and bool((ps.vel_x != 0).any()):
                geom = geom.clone()
                dx = ps.vel_x * float(t_s)
                geom[:, 0] += dx
                geom[:, 1] += dx
            out[kind] = PrimitiveSet(geom, ps.material, ps.color, ps.param, ps.vel_x)
        return out

    def cast(
        self, T_wc: np.ndarray, t_s: float = 0.0
    ) -> tuple[Hits, torch.Tensor, torch.Tensor, dict[int, PrimitiveSet]]:
        """Intersect every supersample ray. Returns hits (flat, Hs*Ws rays in row-major order),
        world directions ``(Hs*Ws, 3)``, the origin ``(3,)`` and the primitives at ``t_s``."""
        T = np.asarray(T_wc, dtype=np.float64)
        if T.shape != (4, 4):
            raise SynthError(f"T_wc must be (4, 4), got {T.shape}")
        R_wc = torch.from_numpy(T[:3, :3].astype(np.float32))
        o = torch.from_numpy(T[:3, 3].astype(np.float32))
        d = (self.dirs_c @ R_wc.T).contiguous()  # (Hs, Ws, 3)
        d = torch.where(d.abs() < 1e-9, torch.full_like(d, 1e-9), d)
        prims = self.primitives_at(t_s)
        heading = float(np.arctan2(T[1, 2], T[0, 2]))  # the optical axis projected on xy
        # Azimuth wedge of every strip from its four corner rays (azimuth is monotonic on lines).
        cols = torch.arange(self.n_strips) * self.strip
        cols_end = torch.clamp(cols + self.strip - 1, max=self.Ws - 1)
        corners = torch.stack((d[0, cols], d[-1, cols], d[0, cols_end], d[-1, cols_end]), 1)  # (S, 4, 3)
        ch, sh = float(np.cos(heading)), float(np.sin(heading))
        az = torch.atan2(-corners[..., 0] * sh + corners[..., 1] * ch, corners[..., 0] * ch + corners[..., 1] * sh)
        az_lo, az_hi = az.amin(1), az.amax(1)
        masks = {
            k: _wedge_cull(_xy_aabb(k, p.geom), o, heading, az_lo, az_hi, self.max_dist)
            for k, p in prims.items()
            if len(p) > 0
        }

        H, W = self.Hs, self.Ws
        t_all = torch.full((H, W), _INF)
        kind_all = torch.zeros((H, W), dtype=torch.int64)
        idx_all = torch.zeros((H, W), dtype=torch.int64)
        # Ground plane z = 0 (the road): t = -o_z / d_z for downward rays.
        t_ground = torch.where(d[..., 2] < 0, -o[2] / d[..., 2], torch.full_like(d[..., 2], _INF))
        ground = torch.isfinite(t_ground)
        t_all = torch.where(ground, t_ground, t_all)
        kind_all[ground] = KIND_GROUND
        for j in range(self.n_strips):
            c0, c1 = j * self.strip, min((j + 1) * self.strip, W)
            ds = d[:, c0:c1].reshape(-1, 3)
            tb = t_all[:, c0:c1].reshape(-1)
            kb = kind_all[:, c0:c1].reshape(-1)
            ib = idx_all[:, c0:c1].reshape(-1)
            for kind, mask in masks.items():
                sel = torch.nonzero(mask[j]).squeeze(1)
                if sel.numel() == 0:
                    continue
                t_k, i_k = _HITTERS[kind](o, ds, prims[kind].geom[sel])
                closer = t_k < tb
                tb = torch.where(closer, t_k, tb)
                kb = torch.where(closer, kind, kb)
                ib = torch.where(closer, sel[i_k], ib)
            t_all[:, c0:c1] = tb.view(H, c1 - c0)
            kind_all[:, c0:c1] = kb.view(H, c1 - c0)
            idx_all[:, c0:c1] = ib.view(H, c1 - c0)
        t_flat, k_flat, i_flat = t_all.reshape(-1), kind_all.reshape(-1), idx_all.reshape(-1)
        d_flat = d.reshape(-1, 3)
        face = torch.zeros_like(k_flat)
        is_box = k_flat == KIND_BOX
        if bool(is_box.any()):
            face[is_box] = _box_face(o, d_flat[is_box], t_flat[is_box], prims[KIND_BOX].geom[i_flat[is_box]])
        return Hits(t_flat, k_flat, i_flat, face), d_flat, o, prims

    def render(self, T_wc: np.ndarray, t_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """RGB ``(H, W, 3)`` float32 in [0, 1] and depth ``(H, W)`` float32 metres (NaN invalid)
        seen by a camera with pose ``T_wc (4, 4)`` (optical frame -> street frame) at time ``t_s``."""
        hits, d, o, prims = self.cast(T_wc, t_s)
        rgb_ss = self.shader.shade(hits, d, o, prims, self.fx_ss)  # (Hs*Ws, 3)
        s, H, W = self.ss, self.height, self.width
        rgb = rgb_ss.view(H, s, W, s, 3).mean(dim=(1, 3))
        depth = _pixel_depth(hits, H, W, s)
        return rgb.clamp(0.0, 1.0).numpy(), depth.numpy()


def _box_face(o: torch.Tensor, d: torch.Tensor, t: torch.Tensor, geom: torch.Tensor) -> torch.Tensor:
    """Face id (R,) 0..5 (-x, +x, -y, +y, -z, +z) through which each ray enters its box."""
    inv = 1.0 / d
    t0 = (geom[:, 0::2] - o) * inv
    t1 = (geom[:, 1::2] - o) * inv
    axis = torch.minimum(t0, t1).argmax(1)
    positive = torch.gather(d, 1, axis[:, None]).squeeze(1) < 0  # entering a +face when moving to -
    return axis * 2 + positive.to(torch.int64)


def _pixel_depth(hits: Hits, H: int, W: int, s: int) -> torch.Tensor:
    """Per-pixel depth (H, W): harmonic mean of the supersamples' z-depths when they all hit the
    same face of the same primitive, else NaN (edges, sky)."""
    t = hits.t.view(H, s, W, s)
    key = (hits.kind * 10_000_000 + hits.index * 8 + hits.face).view(H, s, W, s)
    same = (key == key[:, :1, :, :1]).all(dim=3).all(dim=1)
    finite = torch.isfinite(t).all(dim=3).all(dim=1)
    inv = (1.0 / t).mean(dim=(1, 3))
    return torch.where(same & finite, 1.0 / inv, torch.full_like(inv, float("nan")))
