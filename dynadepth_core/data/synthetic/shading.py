"""Materials and shading: (hit, surface coordinates) -> linear RGB in [0, 1].

Each material is a procedural function of surface coordinates in metres (road: x, y; facades:
along-facade coordinate and height; ...), pre-filtered over the sample footprint (:mod:`.textures`),
so the images carry texture at every scale (asphalt grain, paving joints, bricks, windows, leaves)
without aliasing. Lighting is view-independent (Lambert sun + ambient + a little sky light and a
distance haze), so the same surface point has the same colour in every frame, as the photometric
loss assumes. Sky is a gradient with clouds, a function of the ray direction only (at infinity).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch

from dynadepth_core.data.synthetic.textures import ValueNoise, box_coverage, stripe
from dynadepth_core.data.synthetic.world import (
    CAR_BODY,
    CAR_GLASS,
    FACADE,
    FENCE,
    FOLIAGE,
    HEDGE,
    KERB,
    PARKING_LANE_M,
    POLE,
    ROAD,
    ROOF,
    SIDEWALK,
    SIGN,
    TRUNK,
    TYRE,
    WALL,
    PrimitiveSet,
    Scene,
)

if TYPE_CHECKING:
    from dynadepth_core.data.synthetic.renderer import Hits

MaterialFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
"""(points (M, 3), normals (M, 3), footprints (M,), base colours (M, 3), params (M, 4)) -> albedo (M, 3)."""

_KIND_GROUND, _KIND_BOX, _KIND_CYL, _KIND_SPH = 1, 2, 3, 4
_UP = torch.tensor([[0.0, 0.0, 1.0]])
N_MATERIALS = 16
_FACE_NORMALS = torch.tensor(
    [[-1.0, 0, 0], [1.0, 0, 0], [0, -1.0, 0], [0, 1.0, 0], [0, 0, -1.0], [0, 0, 1.0]], dtype=torch.float32
)


def _col(c: tuple[float, float, float]) -> torch.Tensor:
    return torch.tensor(c, dtype=torch.float32)


class Shader:
    """Shades the hits of one scene (noise tables and light set up once per scene)."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.noise = ValueNoise(scene.seed * 7919 + 17)
        st = scene.style
        sun = torch.tensor(st.sun_dir, dtype=torch.float32)
        self.sun = sun / sun.norm()
        self.ambient = st.ambient
        self.horizon, self.zenith = _col(st.sky_horizon), _col(st.sky_zenith)
        # Scene-wide tables: row 0 is the road plane, then boxes, cylinders, spheres.
        sets = (scene.boxes, scene.cylinders, scene.spheres)
        sizes = [len(ps) for ps in sets]
        self.offsets = torch.tensor([0, 0, 1, 1 + sizes[0], 1 + sizes[0] + sizes[1]], dtype=torch.int64)
        self.mat_table = torch.cat([torch.tensor([ROAD])] + [ps.material for ps in sets])
        self.color_table = torch.cat([torch.zeros(1, 3)] + [ps.color for ps in sets])
        self.param_table = torch.cat([torch.zeros(1, 4)] + [ps.param for ps in sets])
        rng = torch.Generator().manual_seed(scene.seed * 31 + 5)
        # Crosswalks at a few street positions.
        x0, x1 = scene.x_range
        n_cw = max(1, int((x1 - x0) / 150))
        self.crosswalks = x0 + 60 + torch.rand(n_cw, generator=rng) * (x1 - x0 - 60)
        # Randomized worlds (scene.look set): sky, sun colour/strength, tinted ambient, cast shadows.
        self.look = scene.look
        self.shadow_fn: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor] | None = None
        if self.look is not None:
            lk = self.look
            self.sun = torch.tensor(lk.sun_dir, dtype=torch.float32)
            self.sun = self.sun / self.sun.norm()
            self.ambient = lk.ambient
            self.horizon, self.zenith = _col(lk.sky_horizon), _col(lk.sky_zenith)
            z = self.zenith / self.zenith.mean().clamp(min=1e-3)
            self.amb_rgb = (0.75 + 0.25 * z).clamp(0.6, 1.3)
            self.sun_rgb = _col(lk.sun_color) * lk.sun_strength
            self.cloud_rgb = _col(lk.cloud_color)

    # -------------------------------------------------------------------------------- entry point
    def shade(
        self,
        hits: Hits,
        d: torch.Tensor,
        o: torch.Tensor,
        prims: dict[int, PrimitiveSet],
        fx_px: float,
        strip: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Colours (R, 3) of the rays ``d (R, 3)`` from ``o (3,)`` with hit records ``hits``;
        ``strip (R,)`` int64: the culling strip of each ray (needed for cast shadows)."""
        R = d.shape[0]
        out = torch.empty((R, 3), dtype=torch.float32)
        sky = ~torch.isfinite(hits.t)
        if bool(sky.any()):
            out[sky] = self._sky(d[sky])
        solid = torch.nonzero(~sky).squeeze(1)
        if solid.numel() == 0:
            return out
        # index_select rather than x[idx]: several times faster on CPU for long index tensors.
        t, kind, idx, face = (a.index_select(0, solid) for a in (hits.t, hits.kind, hits.index, hits.face))
        ds = d.index_select(0, solid)
        p = o + t[:, None] * ds
        gid = self.offsets[kind] + idx  # row in the scene-wide material tables (0 = the road plane)
        mat, color, param = (tab.index_select(0, gid) for tab in (self.mat_table, self.color_table, self.param_table))
        n = _FACE_NORMALS.index_select(0, face)  # boxes; the ground has face 0 -> fixed below
        wheel = torch.nonzero((kind == _KIND_BOX) & (mat == TYRE) & (param[:, 0] > 0.5)).squeeze(1)
        if wheel.numel():  # wheel centre from the current (possibly moving) box geometry
            g = prims[_KIND_BOX].geom.index_select(0, idx.index_select(0, wheel))
            param[wheel, 2] = 0.5 * (g[:, 0] + g[:, 1])
        n = torch.where((kind == _KIND_GROUND)[:, None], _UP, n)
        for k in (_KIND_CYL, _KIND_SPH):
            m = torch.nonzero(kind == k).squeeze(1)
            if m.numel() == 0:
                continue
            g = prims[k].geom[idx[m]]
            if k == _KIND_CYL:
                rad = p[m, :2] - g[:, :2]
                n[m] = torch.cat((rad / g[:, 2:3], torch.zeros_like(rad[:, :1])), 1)
            else:
                n[m] = (p[m] - g[:, :3]) / g[:, 3:4]
        dn = ds.norm(dim=1)
        dist = t * dn
        cos_i = ((ds * n).sum(1).abs() / dn).clamp(min=0.02)
        # Footprint of one sample on the surface [m]: the geometric mean of its two axes (the
        # footprint is stretched by 1/cos along the view direction only).
        fp = dist / fx_px / cos_i.sqrt()
        vertical = n[:, 2].abs() < 0.5
        # Vertical faces of sidewalk slabs are kerbs; horizontal faces of buildings are roofs.
        is_box = kind == _KIND_BOX
        mat = torch.where(is_box & vertical & (mat == SIDEWALK), KERB, mat)
        mat = torch.where(is_box & ~vertical & (mat == FACADE), ROOF, mat)
        # Evaluate each material on a contiguous slice (one sort instead of a mask per material).
        order = torch.sort(mat.to(torch.int16), stable=True).indices
        counts = torch.bincount(mat, minlength=N_MATERIALS).tolist()
        ps_, ns_, fps_, cs_, qs_ = (a.index_select(0, order) for a in (p, n, fp, color, param))
        parts, start = [], 0
        fns = self._materials()
        for m_id, cnt in enumerate(counts):
            if cnt == 0:
                continue
            sl = slice(start, start + cnt)
            parts.append(fns[m_id](ps_[sl], ns_[sl], fps_[sl], cs_[sl], qs_[sl]))
            start += cnt
        alb = torch.empty_like(p).index_copy_(0, order, torch.cat(parts))
        # Lambert sun + ambient + sky light (view independent).
        lam = (n @ self.sun).clamp(min=0.0)
        if self.look is None:
            light = self.ambient + (1.0 - self.ambient) * lam + 0.08 * n[:, 2].clamp(min=0.0)
            rgb = alb * light[:, None]
            haze = 1.0 - torch.exp(-dist / 700.0)
        else:
            if self.shadow_fn is not None and strip is not None:
                lit = torch.nonzero(lam > 0).squeeze(1)
                if lit.numel():
                    sun_vis = self.shadow_fn(p.index_select(0, lit), n.index_select(0, lit), strip[solid][lit])
                    lam = lam.index_copy(0, lit, lam.index_select(0, lit) * sun_vis)
            amb = (self.ambient + 0.1 * n[:, 2].clamp(min=0.0))[:, None] * self.amb_rgb
            rgb = alb * (amb + lam[:, None] * self.sun_rgb)
            haze = 1.0 - torch.exp(-dist / self.look.haze_m)
        out.index_copy_(0, solid, torch.lerp(rgb, self.horizon.expand_as(rgb), haze[:, None]))
        return out

    def _materials(self) -> dict[int, MaterialFn]:
        if self.look is not None:
            return {
                **self._default_materials(),
                ROAD: self._ground_city,
                SIDEWALK: self._sidewalk_city,
                FENCE: self._fence,
                WALL: self._wall,
                HEDGE: self._hedge,
            }
        return self._default_materials()

    def _default_materials(self) -> dict[int, MaterialFn]:
        return {
            ROAD: self._road,
            SIDEWALK: self._sidewalk,
            KERB: self._kerb,
            FACADE: self._facade,
            ROOF: self._roof,
            CAR_BODY: self._car_body,
            CAR_GLASS: self._car_glass,
            TYRE: self._tyre,
            POLE: self._pole,
            TRUNK: self._trunk,
            FOLIAGE: self._foliage,
            SIGN: self._sign,
        }

    # -------------------------------------------------------------------------------- helpers
    def _grain(self, u: torch.Tensor, v: torch.Tensor, fp: torch.Tensor, lam: float, octaves: int) -> torch.Tensor:
        return self.noise.fbm(u, v, lam, octaves, fp)

    @staticmethod
    def _facade_uv(p: torch.Tensor, n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Along-face horizontal coordinate and height [m] of points on vertical faces."""
        along = torch.where(n[:, 0].abs() > 0.5, p[:, 1], p[:, 0])
        return along, p[:, 2]

    # -------------------------------------------------------------------------------- materials
    def _sky(self, d: torch.Tensor) -> torch.Tensor:
        if self.look is not None:
            return self._sky_city(d)
        base, cover = self._sky_and_clouds(d, self.scene.style.cloudiness)
        return torch.lerp(base, torch.tensor([0.95, 0.95, 0.96]).expand_as(base), (0.85 * cover)[:, None])

    def _sky_and_clouds(self, d: torch.Tensor, cloudiness: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Horizon-to-zenith gradient (R, 3) and cloud cover (R,) in [0, 1] along ray directions d (R, 3)."""
        dh = d / d.norm(dim=1, keepdim=True)
        elev = dh[:, 2].clamp(min=0.0)
        base = torch.lerp(self.horizon.expand(d.shape[0], 3), self.zenith.expand(d.shape[0], 3), (elev.sqrt())[:, None])
        k = 1.0 / (dh[:, 2].clamp(min=0.02) + 0.12)
        cu, cv = dh[:, 0] * k * 6.0, dh[:, 1] * k * 6.0
        cloud = self.noise.fbm(cu, cv, 4.0, 4, torch.full_like(cu, 0.05))
        cover = ((cloud + 0.35 - 0.6 * (1 - cloudiness)) * 2.5).clamp(0.0, 1.0)
        return base, cover

    def _road(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        x, y = p[:, 0], p[:, 1]
        # Patches (metres), grain (decimetres) and aggregate speckle (centimetres).
        g = (
            0.30
            + 0.07 * self._grain(x, y, fp, 6.0, 3)
            + 0.10 * self._grain(x + 91, y, fp, 0.4, 3)
            + 0.14 * self.noise.fbm(x * 1.3 + 17, y * 1.3, 0.15, 4, fp, gain=0.8)
        )
        alb = torch.stack((g, g * 0.99, g * 1.02), 1)
        st = self.scene.style
        rh = st.road_half_m
        lw = 0.13
        centre = box_coverage(y, -lw / 2, lw / 2, fp) * stripe(x, 9.0, 3.0, fp)
        park = rh - PARKING_LANE_M
        edges = box_coverage(y.abs(), park - lw / 2, park + lw / 2, fp)
        cw = torch.zeros_like(x)
        for xc in self.crosswalks.tolist():
            cw = torch.maximum(
                cw,
                box_coverage(x, xc, xc + 4.0, fp)
                * stripe(y + 100.0, 1.0, 0.5, fp)
                * box_coverage(y.abs(), 0.0, park, fp),
            )
        mark = torch.maximum(torch.maximum(centre, edges), cw) * (0.85 + 0.15 * self._grain(x, y * 3, fp, 0.5, 2))
        alb = torch.lerp(alb, _col(st.marking_color).expand_as(alb), mark[:, None].clamp(0, 1))
        gutter = 1.0 - 0.25 * (1.0 - ((rh - y.abs()) / 0.6).clamp(0, 1))  # darker by the kerb
        return alb * gutter[:, None]

    def _sidewalk(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        x, y = p[:, 0], p[:, 1]
        rh, sw = q[:, 0], q[:, 1]
        slab = 0.6
        joint = torch.maximum(stripe(x, slab, 0.025, fp), stripe(y, slab, 0.025, fp))
        tint = 0.06 * self.noise.sample(torch.floor(x / slab) * 1.37, torch.floor(y / slab) * 1.91)
        g = (
            0.58
            + tint
            + 0.06 * self._grain(x, y, fp, 0.4, 3)
            + 0.04 * self._grain(x, y, fp, 5.0, 2)
            + 0.08 * self.noise.fbm(x + 5, y * 1.1, 0.06, 3, fp, gain=0.8)
        )
        paving = torch.stack((g, g * 0.98, g * 0.95), 1) * (1.0 - 0.35 * joint)[:, None]
        # Behind the sidewalk: lawn and soil patches.
        grass_n = self._grain(x + 13, y, fp, 1.5, 4)
        grass = torch.stack((0.22 + 0.08 * grass_n, 0.36 + 0.12 * grass_n, 0.14 + 0.05 * grass_n), 1)
        soil = self._grain(x, y + 50, fp, 12.0, 2)
        grass = torch.lerp(grass, torch.tensor([0.42, 0.36, 0.28]).expand_as(grass), (soil * 2.0).clamp(0, 1)[:, None])
        behind = box_coverage(y.abs() - rh, sw, 1000.0, fp)
        return torch.lerp(paving, grass, behind[:, None])

    def _kerb(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        u, v = self._facade_uv(p, n)
        g = 0.66 + 0.1 * self._grain(u, v, fp, 0.3, 3) - 0.15 * stripe(u, 1.0, 0.02, fp)
        return torch.stack((g, g, g * 0.97), 1)

    def _facade(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        u, v = self._facade_uv(p, n)
        floor_h, spacing, brick, variant = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        # Plaster: large stains, streaks running down from the windows, fine roughness.
        stains = 0.12 * self._grain(u, v, fp, 4.0, 3) + 0.06 * self.noise.fbm(u * 4.0, v * 0.5, 2.0, 2, fp)
        rough = 0.12 * self.noise.fbm(u + 3.3, v, 0.08, 3, fp, gain=0.8)
        wall = c * (1.0 + stains + rough)[:, None]
        # Bricks: 0.24 x 0.09 m with 1.2 cm mortar, every other course offset by half a brick.
        course = torch.floor(v / 0.09)
        off = 0.12 * torch.remainder(course, 2.0)
        mortar = torch.maximum(stripe(v, 0.09, 0.012, fp), stripe(u + off, 0.24, 0.012, fp))
        btint = 0.08 * self.noise.sample(torch.floor((u + off) / 0.24) * 2.3, course * 1.7)
        brick_col = wall * (1.0 + btint)[:, None]
        brick_col = torch.lerp(brick_col, torch.tensor([0.78, 0.76, 0.72]).expand_as(wall), mortar[:, None])
        wall = torch.where(brick[:, None] > 0.5, brick_col, wall)
        # Upper-floor windows (1.2 x 1.5 m) with a light frame, on a grid of floors x spacing.
        upper = box_coverage(v, floor_h, 1e4, fp)
        wu = stripe(u - 0.5 * spacing + 0.6, spacing, 1.2, fp)
        wv = stripe(v - 0.9, floor_h, 1.5, fp)
        fu = stripe(u - 0.5 * spacing + 0.7, spacing, 1.4, fp)
        fv = stripe(v - 0.8, floor_h, 1.7, fp)
        win = wu * wv * upper
        frame = (fu * fv * upper - win).clamp(0, 1)
        cell_u = torch.floor((u - 0.5 * spacing + 0.6) / spacing)
        cell_v = torch.floor((v - 0.9) / floor_h)
        lit = self.noise.sample(cell_u * 3.1 + variant * 50, cell_v * 2.7)
        frac_v = torch.remainder(v - 0.9, floor_h) / 1.5
        glass_g = 0.12 + 0.18 * frac_v.clamp(0, 1) + 0.1 * lit
        glass = torch.stack((glass_g * 0.85, glass_g * 0.95, glass_g * 1.15), 1)
        # Ground floor: shop windows or doors alternating with wall.
        shop = stripe(u + variant * 7.0, 2.0 * spacing, 1.4 * spacing, fp) * box_coverage(v, 0.35, 2.6, fp)
        door = stripe(u + variant * 11.0, 3.0 * spacing, 1.1, fp) * box_coverage(v, 0.0, 2.2, fp)
        ground_open = torch.where(variant[:, None] > 0.5, shop[:, None], door[:, None]).squeeze(1)
        door_col = torch.stack((0.30 + 0.0 * u, 0.20 + 0.0 * u, 0.12 + 0.0 * u), 1)
        ground_fill = torch.where(variant[:, None] > 0.5, glass, door_col)
        plinth = box_coverage(v, 0.0, 0.4, fp)
        out = torch.lerp(wall, wall * 0.7, plinth[:, None])
        out = torch.lerp(out, torch.tensor([0.88, 0.87, 0.84]).expand_as(out), frame[:, None])
        out = torch.lerp(out, glass, win[:, None])
        out = torch.lerp(out, ground_fill, ground_open[:, None])
        # Contact darkening near the ground (cheap ambient occlusion).
        return out * (0.75 + 0.25 * (v / 1.0).clamp(0, 1))[:, None]

    def _roof(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        g = 0.32 + 0.08 * self._grain(p[:, 0], p[:, 1], fp, 2.0, 3)
        return torch.stack((g, g * 0.95, g * 0.92), 1)

    def _car_body(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        u, v = self._facade_uv(p, n)
        seam = stripe(u, 1.15, 0.02, fp) * box_coverage(v, 0.35, 0.9, fp)
        trim = box_coverage(v, 0.3, 0.42, fp) * (n[:, 2].abs() < 0.5).float()
        # Paint with a soft sky reflection band and dirt towards the sills.
        refl = 0.18 * torch.exp(-(((v - 0.75) / 0.12) ** 2)) - 0.15 * ((0.55 - v) / 0.25).clamp(0, 1)
        dirt = 0.08 * self.noise.fbm(u, v * 2.0, 0.3, 3, fp, gain=0.7)
        out = c * (0.92 + refl + dirt)[:, None] + 0.05 * refl[:, None]
        out = torch.lerp(out, torch.full_like(out, 0.08), torch.maximum(seam, trim)[:, None])
        # Front/rear faces: lamps near the corners and a number plate (param[0] = heading sign).
        along_y = q[:, 1] > 0.5  # param[1] = 1: the vehicle runs along y (randomized worlds)
        n_along = torch.where(along_y, n[:, 1], n[:, 0])
        ends = (n_along.abs() > 0.5).float()
        rear = (n_along * q[:, 0] < 0).float()
        y_rel = torch.remainder(torch.where(along_y, p[:, 0], p[:, 1]) + 50.0, 100.0)  # a smooth lateral coordinate
        lamp_v = box_coverage(v, 0.65, 0.82, fp) * ends
        lamp_u = torch.maximum(stripe(y_rel, 1.35, 0.3, fp), stripe(y_rel + 0.35, 1.35, 0.3, fp))
        lamp = lamp_v * lamp_u
        lamp_col = torch.lerp(
            torch.tensor([0.95, 0.92, 0.8]).expand_as(out),
            torch.tensor([0.75, 0.05, 0.05]).expand_as(out),
            rear[:, None],
        )
        out = torch.lerp(out, lamp_col, lamp[:, None])
        return out

    def _car_glass(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        u, v = self._facade_uv(p, n)
        g = 0.08 + 0.25 * ((v - 0.9) / 0.55).clamp(0, 1) + 0.08 * self._grain(u, v, fp, 0.5, 3)
        glass = torch.stack((g * 0.9, g, g * 1.1), 1)
        pillar = stripe(u, 1.1, 0.12, fp)[:, None]
        glass = torch.lerp(glass, c, pillar * 0.8)
        return torch.where((n[:, 2] > 0.5)[:, None], c * 0.9, glass)

    def _tyre(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        g = 0.06 + 0.05 * self._grain(p[:, 0] + p[:, 1], p[:, 2], fp, 0.2, 3)
        out = torch.stack((g, g, g), 1)
        # Wheel side faces (param = (1, radius, centre x, -)): tyre disc with a light rim, dark arch.
        r = q[:, 1].clamp(min=0.1)  # under-body boxes have no radius
        rho = torch.sqrt((p[:, 0] - q[:, 2]) ** 2 + (p[:, 2] - r) ** 2)
        side = ((n[:, 1].abs() > 0.5) & (q[:, 0] > 0.5)).float()
        rim = box_coverage(rho, 0.0, 0.6 * r, fp) * side
        hub = box_coverage(rho, 0.0, 0.15 * r, fp) * side
        spokes = stripe(torch.atan2(p[:, 2] - r, p[:, 0] - q[:, 2]) * r * 0.5, 0.1 * r, 0.03 * r, fp) * rim
        arch = (1.0 - box_coverage(rho, 0.0, r, fp)) * side
        out = torch.lerp(out, torch.full_like(out, 0.62) + 0.05 * g[:, None], (rim - 0.5 * spokes)[:, None])
        out = torch.lerp(out, torch.full_like(out, 0.3), hub[:, None])
        return torch.lerp(out, torch.full_like(out, 0.02), arch[:, None])

    def _pole(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        band = stripe(p[:, 2], 2.5, 0.1, fp)
        return c * (1.0 + 0.1 * self._grain(p[:, 2], p[:, 0], fp, 0.5, 2) - 0.3 * band)[:, None]

    def _trunk(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        ang = torch.atan2(n[:, 1], n[:, 0]) * 0.2
        return c * (1.0 + 0.35 * self.noise.fbm(ang * 8.0, p[:, 2] * 0.5, 0.6, 3, fp))[:, None]

    def _foliage(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        u = p[:, 0] + 0.7 * p[:, 1] + q[:, 0] * 40.0
        v = p[:, 2] + 0.5 * p[:, 1]
        leaf = self.noise.fbm(u, v, 1.2, 5, fp)
        return c * (0.9 + 0.9 * leaf)[:, None]

    def _sign(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        u, v = self._facade_uv(p, n)
        letters = stripe(u + q[:, 0] * 3.0, 0.28, 0.14, fp) * box_coverage(v, 3.2, 3.6, fp)
        letters = letters * (self.noise.sample(torch.floor(u / 0.28) * 5.3, q[:, 0] * 9.0) > -0.3).float()
        return torch.lerp(c, torch.tensor([0.95, 0.95, 0.92]).expand_as(c), letters[:, None])

    # ------------------------------------------------------------------ randomized-world materials
    def _sky_city(self, d: torch.Tensor) -> torch.Tensor:
        base, cover = self._sky_and_clouds(d, self.look.cloudiness)
        return torch.lerp(base, self.cloud_rgb.expand_as(base), (0.9 * cover)[:, None])

    def _ground_city(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        """The ground plane of a city: asphalt with markings inside the road rectangles, lawn, soil
        and paving elsewhere."""
        lk = self.look
        x, y = p[:, 0], p[:, 1]
        tg = lk.texture_gain
        g = lk.road_albedo * (
            1.0
            + tg
            * (
                0.23 * self._grain(x, y, fp, 6.0, 3)
                + 0.33 * self._grain(x + 91, y, fp, 0.4, 3)
                + 0.45 * self.noise.fbm(x * 1.3 + 17, y * 1.3, 0.15, 4, fp, gain=0.8)
            )
        )
        asphalt = g[:, None] * _col(lk.road_tint)
        insides = []
        for r in self.scene.roads:
            x0, x1, y0, y1 = r.rect()
            insides.append(box_coverage(x, x0, x1, fp) * box_coverage(y, y0, y1, fp))
        cover = torch.zeros_like(x)
        mark = torch.zeros_like(x)
        lw = 0.13
        for i, r in enumerate(self.scene.roads):
            cover = torch.maximum(cover, insides[i])
            if not r.markings:
                continue
            along, across = (x, y - r.centre) if r.axis == 0 else (y, x - r.centre)
            centre = box_coverage(across, -lw / 2, lw / 2, fp) * stripe(along, 9.0, 3.0, fp)
            park = r.half - PARKING_LANE_M
            edges = box_coverage(across.abs(), park - lw / 2, park + lw / 2, fp)
            other = torch.zeros_like(x)
            for j, ins in enumerate(insides):
                if j != i:
                    other = torch.maximum(other, ins)
            mark = torch.maximum(mark, torch.maximum(centre, edges) * insides[i] * (1.0 - other))
        mark = mark * (0.85 + 0.15 * self._grain(x, y * 3, fp, 0.5, 2))
        road = torch.lerp(asphalt, _col(lk.marking_color).expand_as(asphalt), mark[:, None].clamp(0, 1))
        gn = self._grain(x + 13, y, fp, 1.5, 4)
        grass = _col(lk.grass_tint) * (1.0 + 0.4 * tg * gn)[:, None]
        soil = self._grain(x, y + 50, fp, 12.0, 2)
        lawn = torch.lerp(grass, torch.tensor([0.42, 0.36, 0.28]).expand_as(grass), (soil * 2.0).clamp(0, 1)[:, None])
        return torch.lerp(lawn, road, cover[:, None])

    def _sidewalk_city(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        return self._sidewalk(p, n, fp, c, q) * (c / 0.58)

    def _fence(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        u, v = self._facade_uv(p, n)
        period = q[:, 1].clamp(min=0.05)
        slat = stripe(u + q[:, 0] * 3.0, period, 0.55 * period, fp)
        rail = torch.maximum(stripe(v, 0.8, 0.06, fp), box_coverage(v, 0.0, 0.1, fp))
        dark = c * 0.35
        out = torch.lerp(dark, c, torch.maximum(slat, rail)[:, None])
        return out * (1.0 + 0.1 * self._grain(u, v, fp, 0.5, 2))[:, None]

    def _wall(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        u, v = self._facade_uv(p, n)
        tg = self.look.texture_gain
        course = torch.floor(v / 0.2)
        off = 0.2 * torch.remainder(course, 2.0)
        joints = torch.maximum(stripe(v, 0.2, 0.015, fp), stripe(u + off, 0.4, 0.015, fp))
        blocks = (q[:, 0] > 0.5).float() * joints
        tint = 0.1 * tg * self.noise.sample(torch.floor((u + off) / 0.4) * 1.9, course * 2.3)
        out = c * (1.0 + tint + 0.15 * tg * self._grain(u, v, fp, 1.0, 3))[:, None]
        return torch.lerp(out, out * 0.6, blocks[:, None])

    def _hedge(
        self, p: torch.Tensor, n: torch.Tensor, fp: torch.Tensor, c: torch.Tensor, q: torch.Tensor
    ) -> torch.Tensor:
        u, v = self._facade_uv(p, n)
        leaf = self.noise.fbm(u + p[:, 2] * 0.3 + q[:, 0] * 20.0, v + p[:, 0] * 0.1, 0.8, 5, fp)
        return c * (0.85 + 0.9 * leaf)[:, None]
