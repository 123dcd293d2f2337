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
    """Nearest entry ``t (R,)`` and box index ``(R,)`` of rays ``d (R, 3)`` from ``o (3,)``.

    Slab test per axis on (R, N) tensors (no (R, N, 3) stacking: reductions over a size-3 axis
    are several times slower in torch than elementwise min/max).
    """
    inv = 1.0 / d
    lo = geom[:, 0::2] - o  # (N, 3): xmin, ymin, zmin relative to the origin
    hi = geom[:, 1::2] - o
    t_near = t_far = None
    for a in range(3):
        ia = inv[:, a : a + 1]
        t0, t1 = ia * lo[:, a], ia * hi[:, a]
        mn, mx = torch.minimum(t0, t1), torch.maximum(t0, t1)
        t_near = mn if t_near is None else torch.maximum(t_near, mn)
        t_far = mx if t_far is None else torch.minimum(t_far, mx)
    assert t_near is not None and t_far is not None
    hit = (t_near <= t_far) & (t_near > _EPS_T)
    return torch.where(hit, t_near, _INF).min(1)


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


def _shadow_boxes(q: torch.Tensor, s: torch.Tensor, geom: torch.Tensor) -> torch.Tensor:
    """Does the ray ``q + t s`` (t > 0) from each point ``q (M, 3)`` hit any box (N, 6)? -> (M,) bool."""
    t_near = t_far = None
    for a in range(3):
        sa = float(s[a])
        if abs(sa) < 1e-9:
            sa = 1e-9
        inv = 1.0 / sa
        lo = (geom[:, 2 * a] - q[:, a : a + 1]) * inv
        hi = (geom[:, 2 * a + 1] - q[:, a : a + 1]) * inv
        mn, mx = (lo, hi) if inv > 0 else (hi, lo)
        t_near = mn if t_near is None else torch.maximum(t_near, mn)
        t_far = mx if t_far is None else torch.minimum(t_far, mx)
    assert t_near is not None and t_far is not None
    return ((t_near <= t_far) & (t_far > 0)).any(1)


def _shadow_cylinders(q: torch.Tensor, s: torch.Tensor, geom: torch.Tensor) -> torch.Tensor:
    """Shadow-ray test against vertical cylinders ``[cx, cy, r, zmin, zmax]`` -> (M,) bool."""
    sx, sy, sz = float(s[0]), float(s[1]), max(float(s[2]), 1e-6)
    a = max(sx * sx + sy * sy, 1e-12)
    ox = q[:, 0:1] - geom[:, 0]
    oy = q[:, 1:2] - geom[:, 1]
    b = sx * ox + sy * oy
    c = ox * ox + oy * oy - geom[:, 2] ** 2
    disc = b * b - a * c
    root = torch.sqrt(disc.clamp(min=0.0))
    t0, t1 = (-b - root) / a, (-b + root) / a
    z0 = (geom[:, 3] - q[:, 2:3]) / sz
    z1 = (geom[:, 4] - q[:, 2:3]) / sz
    lo = torch.maximum(torch.maximum(t0, z0), torch.zeros_like(t0))
    hi = torch.minimum(t1, z1)
    return ((disc > 0) & (lo <= hi)).any(1)


def _shadow_spheres(q: torch.Tensor, s: torch.Tensor, geom: torch.Tensor) -> torch.Tensor:
    """Shadow-ray test against spheres ``[cx, cy, cz, r]`` (unit ``s``) -> (M,) bool."""
    ox = q[:, 0:1] - geom[:, 0]
    oy = q[:, 1:2] - geom[:, 1]
    oz = q[:, 2:3] - geom[:, 2]
    b = float(s[0]) * ox + float(s[1]) * oy + float(s[2]) * oz
    c = ox * ox + oy * oy + oz * oz - geom[:, 3] ** 2
    disc = b * b - c
    return ((disc > 0) & (-b + torch.sqrt(disc.clamp(min=0.0)) > 0)).any(1)


_SHADOW_HITTERS = {KIND_BOX: _shadow_boxes, KIND_CYL: _shadow_cylinders, KIND_SPH: _shadow_spheres}


class Renderer:
    """Render RGB + GT depth of a scene from camera poses (adaptive supersampling).

    Pass 1 casts one ray through every pixel centre. Pixels whose 3 x 3 neighbourhood hits the
    same face of the same primitive are interior: they are shaded once with the pixel's footprint
    (the textures are pre-filtered, so this equals the average over the pixel). The others are
    silhouette pixels: pass 2 casts ``supersample^2`` rays through each and averages their colours.
    This is what 2 x 2 supersampling gives at the edges, at about a third of the cost.

    Args:
        scene: the street (:func:`~.world.generate_scene`).
        K: intrinsics (3, 3) at the output size; width, height: output size [px].
        supersample: rays per silhouette pixel and axis (2 -> 4 rays).
        strip_px: width of a culling strip [px].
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
        self.fx = float(K[0, 0])
        self.fy = float(K[1, 1])
        self.cx, self.cy = float(K[0, 2]), float(K[1, 2])
        u = torch.arange(width, dtype=torch.float64)
        v = torch.arange(height, dtype=torch.float64)
        xn = ((u - self.cx) / self.fx)[None, :].expand(height, width)
        yn = ((v - self.cy) / self.fy)[:, None].expand(height, width)
        self.dirs_c = torch.stack((xn, yn, torch.ones_like(xn)), -1).to(torch.float32)  # (H, W, 3)
        sub = (torch.arange(supersample, dtype=torch.float64) + 0.5) / supersample - 0.5
        du, dv = torch.meshgrid(sub, sub, indexing="xy")
        # Camera-frame offsets of the supersamples from the pixel-centre ray (S, 3), S = ss^2.
        self.sub_c = torch.stack(
            (du.reshape(-1) / self.fx, dv.reshape(-1) / self.fy, torch.zeros(supersample**2, dtype=torch.float64)), 1
        ).to(torch.float32)
        self.strip = max(1, min(strip_px, width))
        self.n_strips = (width + self.strip - 1) // self.strip
        self.shader = Shader(scene)
        self.T_sw: np.ndarray | None = None  # street frame <- world (4, 4); None: the same frame
        self._occluders: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        look = scene.look
        if look is not None and look.shadows:
            self._setup_shadows(np.asarray(look.sun_dir, dtype=np.float64))

    # ------------------------------------------------------------------ cast shadows (randomized worlds)
    def _setup_shadows(self, sun: np.ndarray) -> None:
        """Static occluders per kind (no sidewalk slabs, nothing moving) and the xy boxes of the
        ground regions they can shade: the footprint swept away from the sun down to z = 0."""
        from dynadepth_core.data.synthetic.world import SIDEWALK

        sun = sun / np.linalg.norm(sun)
        self.sun_t = torch.tensor(sun, dtype=torch.float32)
        shift = -sun[:2] / max(sun[2], 0.05)  # xy shift of a shadow per metre of height
        for kind, ps in (
            (KIND_BOX, self.scene.boxes),
            (KIND_CYL, self.scene.cylinders),
            (KIND_SPH, self.scene.spheres),
        ):
            if len(ps) == 0:
                continue
            keep = ps.vel_x == 0
            if kind == KIND_BOX:
                keep &= ps.material != SIDEWALK
            idx = torch.nonzero(keep).squeeze(1)
            if idx.numel() == 0:
                continue
            g = ps.geom.index_select(0, idx)
            zmax = g[:, 5] if kind == KIND_BOX else (g[:, 4] if kind == KIND_CYL else g[:, 2] + g[:, 3])
            fp = _xy_aabb(kind, g)
            dx, dy = float(shift[0]) * zmax, float(shift[1]) * zmax
            aabb = torch.stack(
                (
                    torch.minimum(fp[:, 0], fp[:, 0] + dx),
                    torch.maximum(fp[:, 1], fp[:, 1] + dx),
                    torch.minimum(fp[:, 2], fp[:, 2] + dy),
                    torch.maximum(fp[:, 3], fp[:, 3] + dy),
                ),
                1,
            )
            self._occluders[kind] = (g, aabb)

    def _sun_visibility(
        self, p: torch.Tensor, n: torch.Tensor, strip: torch.Tensor, masks: dict[int, torch.Tensor]
    ) -> torch.Tensor:
        """1 where the sun ray from surface points ``p (M, 3)`` (normals ``n``) is free, else 0 (M,).
        ``strip (M,)``: the culling strip of each point; ``masks``: (S, N) occluder candidates."""
        s = self.sun_t
        out = torch.ones(p.shape[0])
        q = p + 0.02 * n
        order = torch.sort(strip, stable=True).indices
        counts = torch.bincount(strip, minlength=self.n_strips).tolist()
        start = 0
        for j, cnt in enumerate(counts):
            if cnt == 0:
                continue
            sel = order[start : start + cnt]
            start += cnt
            qs = q.index_select(0, sel)
            blocked = torch.zeros(cnt, dtype=torch.bool)
            for kind, (g_all, _) in self._occluders.items():
                cand = torch.nonzero(masks[kind][j]).squeeze(1)
                if cand.numel() == 0:
                    continue
                g = g_all.index_select(0, cand)
                blocked |= _SHADOW_HITTERS[kind](qs, s, g)
            out[sel] = (~blocked).float()
        return out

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

    def _shadow_masks(self, R_wc: torch.Tensor, o: torch.Tensor, heading: float) -> dict[int, torch.Tensor]:
        """(S, N) occluders whose shadow region meets each strip's wedge (conservative)."""
        az_lo, az_hi = self._wedges(R_wc, heading)
        return {
            k: _wedge_cull(aabb, o, heading, az_lo, az_hi, self.max_dist) for k, (_, aabb) in self._occluders.items()
        }

    def _wedges(self, R_wc: torch.Tensor, heading: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Azimuth bounds (S,) each of the strips' wedges relative to ``heading``."""
        c0 = torch.arange(self.n_strips, dtype=torch.float64) * self.strip - 0.5
        c1 = torch.clamp(c0 + self.strip, max=self.width - 0.5)
        xs = torch.stack((c0, c0, c1, c1), 1)
        ys = torch.tensor([-0.5, self.height - 0.5, -0.5, self.height - 0.5], dtype=torch.float64).expand_as(xs)
        corners_c = torch.stack(((xs - self.cx) / self.fx, (ys - self.cy) / self.fy, torch.ones_like(xs)), -1)
        corners = corners_c.to(torch.float32) @ R_wc.T  # (S, 4, 3)
        ch, sh = float(np.cos(heading)), float(np.sin(heading))
        az = torch.atan2(-corners[..., 0] * sh + corners[..., 1] * ch, corners[..., 0] * ch + corners[..., 1] * sh)
        return az.amin(1) - 1e-4, az.amax(1) + 1e-4

    def _strip_masks(
        self, R_wc: torch.Tensor, o: torch.Tensor, heading: float, prims: dict[int, PrimitiveSet]
    ) -> dict[int, torch.Tensor]:
        """(S, N) visibility of every primitive in every strip's azimuth wedge (from its corner rays,
        at the pixel *edges* so that supersamples are covered; azimuth is monotonic along lines)."""
        az_lo, az_hi = self._wedges(R_wc, heading)
        return {
            k: _wedge_cull(_xy_aabb(k, p.geom), o, heading, az_lo, az_hi, self.max_dist)
            for k, p in prims.items()
            if len(p) > 0
        }

    def _cast_groups(
        self,
        o: torch.Tensor,
        groups: list[tuple[int, torch.Tensor]],
        masks: dict[int, torch.Tensor],
        prims: dict[int, PrimitiveSet],
    ) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Nearest hits (t, kind, index) of ray groups ``[(strip j, d (R, 3)), ...]``."""
        out = []
        for j, d in groups:
            t = torch.where(d[:, 2] < 0, -o[2] / d[:, 2], torch.full_like(d[:, 2], _INF))  # ground z = 0
            kind = torch.where(torch.isfinite(t), KIND_GROUND, KIND_SKY)
            idx = torch.zeros_like(kind)
            for k, mask in masks.items():
                sel = torch.nonzero(mask[j]).squeeze(1)
                if sel.numel() == 0:
                    continue
                t_k, i_k = _HITTERS[k](o, d, prims[k].geom[sel])
                closer = t_k < t
                t = torch.where(closer, t_k, t)
                kind = torch.where(closer, k, kind)
                idx = torch.where(closer, sel[i_k], idx)
            out.append((t, kind, idx))
        return out

    def _faces(self, o: torch.Tensor, d: torch.Tensor, hits: Hits, prims: dict[int, PrimitiveSet]) -> Hits:
        box = torch.nonzero(hits.kind == KIND_BOX).squeeze(1)
        if box.numel():
            geom = prims[KIND_BOX].geom.index_select(0, hits.index.index_select(0, box))
            face = _box_face(o, d.index_select(0, box), geom)
            hits.face.index_copy_(0, box, face)
        return hits

    def render(self, T_wc: np.ndarray, t_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """RGB ``(H, W, 3)`` float32 in [0, 1] and depth ``(H, W)`` float32 metres (NaN invalid)
        seen by a camera with pose ``T_wc (4, 4)`` (optical frame -> street frame) at time ``t_s``.

        The depth is the exact z-depth of the pixel-centre ray; it is NaN for sky and for
        silhouette pixels whose supersamples do not all hit the same face as the centre ray.
        """
        T = np.asarray(T_wc, dtype=np.float64)
        if T.shape != (4, 4):
            raise SynthError(f"T_wc must be (4, 4), got {T.shape}")
        if self.T_sw is not None:  # graded street: the world w is gravity-aligned, the scene is in s
            T = self.T_sw @ T
        H, W, S = self.height, self.width, self.ss**2
        R_wc = torch.from_numpy(T[:3, :3].astype(np.float32))
        o = torch.from_numpy(T[:3, 3].astype(np.float32))
        d = _no_zero(self.dirs_c @ R_wc.T)  # (H, W, 3)
        prims = self.primitives_at(t_s)
        heading = float(np.arctan2(T[1, 2], T[0, 2]))  # the optical axis projected on xy
        masks = self._strip_masks(R_wc, o, heading, prims)
        if self._occluders:
            sh_masks = self._shadow_masks(R_wc, o, heading)
            self.shader.shadow_fn = lambda p_, n_, s_: self._sun_visibility(p_, n_, s_, sh_masks)
        # Pass 1: pixel centres, strip by strip.
        cols = [(j * self.strip, min((j + 1) * self.strip, W)) for j in range(self.n_strips)]
        res = self._cast_groups(o, [(j, d[:, a:b].reshape(-1, 3)) for j, (a, b) in enumerate(cols)], masks, prims)
        t1 = torch.empty(H, W)
        k1 = torch.empty(H, W, dtype=torch.int64)
        i1 = torch.empty(H, W, dtype=torch.int64)
        for (a, b), (t, k, i) in zip(cols, res, strict=True):
            t1[:, a:b], k1[:, a:b], i1[:, a:b] = t.view(H, b - a), k.view(H, b - a), i.view(H, b - a)
        d_flat = d.reshape(-1, 3)
        centre = self._faces(
            o,
            d_flat,
            Hits(t1.reshape(-1), k1.reshape(-1), i1.reshape(-1), torch.zeros(H * W, dtype=torch.int64)),
            prims,
        )
        key = _hit_key(centre).view(H, W)
        edge = _silhouettes(key)
        # Pass 2: supersamples of silhouette pixels, grouped by strip.
        e_idx = torch.nonzero(edge.reshape(-1)).squeeze(1)
        e_col = e_idx % W
        off = self.sub_c @ R_wc.T  # (S, 3)
        groups, order, strip_ids = [], [], []
        for j, (a, b) in enumerate(cols):
            sel = e_idx[(e_col >= a) & (e_col < b)]
            if sel.numel():
                groups.append((j, _no_zero((d_flat.index_select(0, sel)[:, None, :] + off[None]).reshape(-1, 3))))
                order.append(sel)
                strip_ids.append(torch.full((sel.numel() * S,), j, dtype=torch.int64))
        res2 = self._cast_groups(o, groups, masks, prims)
        if order:
            e_sorted = torch.cat(order)
            d2 = torch.cat([g for _, g in groups])
            sub = self._faces(
                o,
                d2,
                Hits(
                    torch.cat([r[0] for r in res2]),
                    torch.cat([r[1] for r in res2]),
                    torch.cat([r[2] for r in res2]),
                    torch.zeros(d2.shape[0], dtype=torch.int64),
                ),
                prims,
            )
        else:
            e_sorted = torch.zeros(0, dtype=torch.int64)
            d2 = torch.zeros(0, 3)
            sub = Hits(
                torch.zeros(0),
                torch.zeros(0, dtype=torch.int64),
                torch.zeros(0, dtype=torch.int64),
                torch.zeros(0, dtype=torch.int64),
            )
        # Shade interior pixels once (pixel footprint) and silhouette supersamples (sub-pixel footprint).
        interior = torch.nonzero(~edge.reshape(-1)).squeeze(1)
        rgb = torch.empty(H * W, 3)
        strip_int = (interior % W) // self.strip if self._occluders else None
        c_int = self.shader.shade(
            _take(centre, interior), d_flat.index_select(0, interior), o, prims, self.fx, strip_int
        )
        rgb.index_copy_(0, interior, c_int)
        if e_sorted.numel():
            strip_sub = torch.cat(strip_ids) if self._occluders else None
            c_sub = self.shader.shade(sub, d2, o, prims, self.fx * self.ss, strip_sub)
            rgb.index_copy_(0, e_sorted, c_sub.view(-1, S, 3).mean(1))
        # Depth: the centre ray's z-depth where the whole pixel sees one face.
        depth = centre.t.clone()
        if e_sorted.numel():
            same = (_hit_key(sub).view(-1, S) == _hit_key(centre)[e_sorted][:, None]).all(1)
            depth[e_sorted[~same]] = _INF
        depth = torch.where(torch.isfinite(depth), depth, torch.full_like(depth, float("nan")))
        return rgb.view(H, W, 3).clamp(0.0, 1.0).numpy(), depth.view(H, W).numpy()


def _no_zero(d: torch.Tensor) -> torch.Tensor:
    """Replace exact-zero direction components (slab tests divide by them) with a tiny value."""
    return torch.where(d.abs() < 1e-9, torch.full_like(d, 1e-9), d)


def _take(h: Hits, i: torch.Tensor) -> Hits:
    return Hits(*(a.index_select(0, i) for a in (h.t, h.kind, h.index, h.face)))


def _hit_key(h: Hits) -> torch.Tensor:
    """One integer per hit identifying (kind, primitive, face); sky = 0."""
    return h.kind * 100_000_000 + h.index * 8 + h.face


def _silhouettes(key: torch.Tensor) -> torch.Tensor:
    """(H, W) bool: pixels whose 3 x 3 neighbourhood does not share one hit key."""
    pad = torch.nn.functional.pad(key[None, None].to(torch.float64), (1, 1, 1, 1), mode="replicate")[0, 0]
    H, W = key.shape
    edge = torch.zeros(H, W, dtype=torch.bool)
    kf = key.to(torch.float64)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            if dy == 1 and dx == 1:
                continue
            edge |= pad[dy : dy + H, dx : dx + W] != kf
    return edge


def _box_face(o: torch.Tensor, d: torch.Tensor, geom: torch.Tensor) -> torch.Tensor:
    """Face id (R,) 0..5 (-x, +x, -y, +y, -z, +z) through which each ray enters its box."""
    inv = 1.0 / d
    t0 = (geom[:, 0::2] - o) * inv
    t1 = (geom[:, 1::2] - o) * inv
    axis = torch.minimum(t0, t1).argmax(1)
    positive = torch.gather(d, 1, axis[:, None]).squeeze(1) < 0  # entering a +face when moving to -
    return axis * 2 + positive.to(torch.int64)
