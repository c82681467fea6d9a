"""Per-pixel ray casting of street scenes: exact depth, hence exact two-view ground truth.

Pixel convention (OpenCV's): integer pixel coordinates are pixel centres, so the ray of pixel
(u, v) is K^-1 [u, v, 1]. Anti-aliasing casts ``s x s`` rays per pixel (an ``s``-times larger
image whose intrinsics are ``s fx, s cx + (s - 1) / 2``) and box-filters them down. Surfaces are
Lambertian under a fixed sun, so a world point has the same colour from every view; textures
are mip-mapped by the pixel footprint. Sensor effects (exposure, gamma, Gaussian noise) are
applied after the box filter.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import cv2
import numpy as np

from deepfepe.scenes import textures
from deepfepe.scenes.scene import Scene

NEAR = 0.05  # metres


def _rows(a: np.ndarray) -> np.ndarray:
    """(n,) view of a C-contiguous (n, 3) float32 array, one opaque 12-byte item per row: row
    gathers and scatters through it move whole rows at once."""
    return a.view(np.dtype((np.void, 12))).reshape(-1)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: image (height, width) and intrinsics (fx, fy, cx, cy) in pixels."""

    height: int
    width: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def upsampled(self, s: int) -> "Camera":
        """The camera whose ``s x s`` pixel blocks box-filter down to this one."""
        off = (s - 1) / 2.0
        return Camera(self.height * s, self.width * s, self.fx * s, self.fy * s, self.cx * s + off, self.cy * s + off)

    @classmethod
    def from_params(cls, render: Mapping[str, Any]) -> "Camera":
        h, w = render["image_size"]
        fx, fy, cx, cy = render["intrinsics"]
        return cls(int(h), int(w), float(fx), float(fy), float(cx), float(cy))


@dataclass(frozen=True)
class Appearance:
    exposure: float
    gamma: float
    noise_std: float
    sun_elevation_deg: float

    @classmethod
    def from_params(cls, ap: Mapping[str, Any]) -> "Appearance":
        return cls(float(ap["exposure"]), float(ap["gamma"]), float(ap["noise_std"]), float(ap["sun_elevation_deg"]))


class Renderer:
    """Renders a :class:`Scene` from camera-to-world poses.

    Args:
        scene: the geometry.
        camera: the output camera.
        appearance: exposure, gamma, noise and sun.
        supersample: rays per pixel along each axis (1 disables anti-aliasing).
        max_depth: geometry farther than this (metres) is not drawn; the ground fades into sky.
    """

    def __init__(self, scene: Scene, camera: Camera, appearance: Appearance, supersample: int, max_depth: float):
        self.scene = scene
        self.camera = camera
        self.app = appearance
        self.s = int(supersample)
        self.max_depth = float(max_depth)
        self.hi = camera.upsampled(self.s)
        v, u = np.mgrid[0 : self.hi.height, 0 : self.hi.width].astype(np.float64)
        # Rays with unit z: the ray parameter equals the z-depth. Per-pixel work runs in float32
        # (1.7x faster than float64; 1e-7 relative is micrometres at the far plane).
        self.rays = np.stack([(u - self.hi.cx) / self.hi.fx, (v - self.hi.cy) / self.hi.fy, np.ones_like(u)], -1).astype(np.float32)
        self.ray_norm = np.linalg.norm(self.rays, axis=-1)
        self.ray_xyz = tuple(np.ascontiguousarray(self.rays[..., k]) for k in range(3))
        el = np.deg2rad(appearance.sun_elevation_deg)
        sun = np.array([0.45 * np.cos(el), -np.sin(el), 0.9 * np.cos(el)])  # y is down: the sun is above
        self.sun = sun / np.linalg.norm(sun)
        normals = scene.normal if len(scene.origin) else np.zeros((0, 3))
        # Two-sided Lambert plus ambient; per surface, so identical from every view.
        self.shade = 0.45 + 0.55 * np.abs(normals @ self.sun)
        self.ground_shade = 0.45 + 0.55 * abs(self.sun[1])
        self.centres = scene.origin + 0.5 * (scene.U + scene.V)
        # View-independent per-quad terms of the ray-quad intersection.
        self.uxv = np.cross(scene.U, scene.V)
        self.u2 = (scene.U * scene.U).sum(1)
        self.v2 = (scene.V * scene.V).sum(1)
        self.u_len32, self.v_len32 = np.sqrt(self.u2).astype(np.float32), np.sqrt(self.v2).astype(np.float32)
        self.u_offset32 = np.asarray(scene.u_offset).astype(np.float32)
        # Appearance per surface: row 0 the ground, row q + 1 quad q.
        self.surf_texture = np.concatenate([[scene.ground_texture], scene.texture]).astype(np.int64)
        self.surf_tile = np.concatenate([[[scene.ground_tile_m] * 2], scene.tile_m]).astype(np.float32)
        self.surf_tint = np.concatenate([[[1.0, 1.0, 1.0]], scene.tint]).astype(np.float32)
        self.surf_shade = np.concatenate([[self.ground_shade * 0.8], self.shade]).astype(np.float32)
        self.surf_tile_u, self.surf_tile_v = (np.ascontiguousarray(self.surf_tile[:, k]) for k in range(2))
        self.surf_gain = self.surf_tint * self.surf_shade[:, None]  # colour factor per surface
        self.radii = 0.5 * np.linalg.norm(scene.U + scene.V, axis=1) + 0.5 * np.linalg.norm(scene.U - scene.V, axis=1)

    # --- geometry -----------------------------------------------------------------------
    def _visible_quads(self, R_cw: np.ndarray, c: np.ndarray) -> np.ndarray:
        dist = np.linalg.norm(self.centres - c, axis=1) - self.radii
        fwd = R_cw[2]
        ahead = (self.centres - c) @ fwd + self.radii > NEAR
        return np.nonzero((dist < self.max_depth) & ahead)[0]

    def _bbox(self, corners_c: np.ndarray) -> tuple[int, int, int, int] | None:
        """Pixel bounding box (r0, r1, c0, c1) of a convex polygon in camera coordinates."""
        z = corners_c[:, 2]
        if (z < NEAR).all():
            return None
        if (z < NEAR).any():
            # Clip against the near plane (Sutherland-Hodgman for one plane).
            poly = []
            n = len(corners_c)
            for i in range(n):
                a, b = corners_c[i], corners_c[(i + 1) % n]
                ina, inb = a[2] >= NEAR, b[2] >= NEAR
                if ina:
                    poly.append(a)
                if ina != inb:
                    t = (NEAR - a[2]) / (b[2] - a[2])
                    poly.append(a + t * (b - a))
            corners_c = np.array(poly)
        return self._projected_boxes(corners_c[None])[0]

    def _projected_boxes(self, corners_c: np.ndarray) -> list[tuple[int, int, int, int] | None]:
        """Pixel boxes (r0, r1, c0, c1), None where empty, of Q polygons corners_c (Q, n, 3) whose
        corners all lie in front of the near plane."""
        u = self.hi.fx * corners_c[..., 0] / corners_c[..., 2] + self.hi.cx
        v = self.hi.fy * corners_c[..., 1] / corners_c[..., 2] + self.hi.cy
        c0, c1 = np.maximum(np.floor(u.min(1)), 0.0), np.minimum(np.ceil(u.max(1)) + 1, float(self.hi.width))
        r0, r1 = np.maximum(np.floor(v.min(1)), 0.0), np.minimum(np.ceil(v.max(1)) + 1, float(self.hi.height))
        return [None if c0[k] >= c1[k] or r0[k] >= r1[k] else (int(r0[k]), int(r1[k]), int(c0[k]), int(c1[k]))
                for k in range(len(corners_c))]

    def _bboxes(self, corners_c: np.ndarray) -> list[tuple[int, int, int, int] | None]:
        """:meth:`_bbox` of Q quads, corners_c (Q, 4, 3): projected at once where every corner is in
        front of the near plane, one by one (with clipping) where one is not."""
        front = (corners_c[..., 2] >= NEAR).all(1)
        boxes = self._projected_boxes(corners_c[front]) if front.any() else []
        at = np.cumsum(front) - 1
        return [boxes[at[k]] if front[k] else self._bbox(corners_c[k]) for k in range(len(corners_c))]

    def cast(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ray-cast one view at the supersampled resolution.

        Args:
            pose: (4, 4) camera-to-world T_w_c.
        Returns:
            depth (H, W) z-depth (inf for sky), surface id (H, W) (-1 ground, -2 sky, else quad),
            tex_u, tex_v (H, W) texture coordinates in metres, footprint (H, W) metres per pixel.
        """
        H, W = self.hi.height, self.hi.width
        f32 = np.float32
        R_wc, c = pose[:3, :3], pose[:3, 3]
        R_cw = R_wc.T
        depth = np.full((H, W), np.inf, f32)
        sid = np.full((H, W), -2, np.int64)
        tu = np.zeros((H, W), f32)
        tv = np.zeros((H, W), f32)
        # Ground plane y = ground_y: world ray direction y-component decides the hit.
        dy = self.rays @ R_wc[1].astype(f32)
        with np.errstate(divide="ignore", invalid="ignore"):
            tg = f32(self.scene.ground_y - c[1]) / dy
        hit = (dy > 1e-9) & (tg > NEAR) & (tg < self.max_depth)
        # (np.compress and np.copyto: the same values as boolean indexing, several times faster.)
        flat_hit = hit.ravel()
        tg_hit = np.compress(flat_hit, tg)
        np.copyto(depth, tg, where=hit)
        np.copyto(sid, -1, where=hit)
        # World x and z of the ground hits (texture coordinates); y is the plane's.
        dw = np.compress(flat_hit, self.rays.reshape(-1, 3), axis=0) @ R_wc.T.astype(f32)
        tg64 = tg_hit.astype(np.float64)
        tu[hit], tv[hit] = c[0] + tg64 * dw[:, 0], c[2] + tg64 * dw[:, 2]
        sc = self.scene
        qs = self._visible_quads(R_cw, c)
        # Every visible quad in camera coordinates at once: origin o, edges U, V, normal n = U x V.
        O, Us, Vs = (sc.origin[qs] - c) @ R_wc, sc.U[qs] @ R_wc, sc.V[qs] @ R_wc
        Ns = self.uxv[qs] @ R_wc
        on, ou, ov = (O * Ns).sum(1), (O * Us).sum(1) / self.u2[qs], (O * Vs).sum(1) / self.v2[qs]
        boxes = self._bboxes(np.stack([O, O + Us, O + Us + Vs, O + Vs], axis=1))
        # Per quad, computed for all at once: the (3, 3) matrix whose product with a ray gives d.n,
        # d.U/|U|^2 and d.V/|V|^2, and the float32 constants of its intersection test.
        mats = np.stack([Ns, Us / self.u2[qs, None], Vs / self.v2[qs, None]], axis=2).astype(f32)
        on32, ou32, ov32 = on.astype(f32), ou.astype(f32), ov.astype(f32)
        with np.errstate(divide="ignore", invalid="ignore"):
            for k, q in enumerate(qs):
                box = boxes[k]
                if box is None:
                    continue
                r0, r1, c0, c1 = box
                d = self.rays[r0:r1, c0:c1]
                # One matmul gives d.n, d.U, d.V per ray; then t = (o.n)/(d.n), a = t d.U/|U|^2 - o.U/|U|^2.
                dots = d @ mats[k]
                t = on32[k] / dots[..., 0]
                a = t * dots[..., 1] - ou32[k]
                b = t * dots[..., 2] - ov32[k]
                dview = depth[r0:r1, c0:c1]
                m = t > NEAR
                m &= a >= 0
                m &= a <= 1
                m &= b >= 0
                m &= b <= 1
                m &= t < dview
                m &= t < self.max_depth
                if not m.any():
                    continue
                # Masked copies of whole-box arrays: the same values as boolean-index assignment, faster.
                np.copyto(dview, t, where=m)
                np.copyto(sid[r0:r1, c0:c1], q, where=m)
                np.copyto(tu[r0:r1, c0:c1], a * self.u_len32[q] + self.u_offset32[q], where=m)
                # Texture rows run top-down, b runs along V (upwards on facades): hence the sign.
                np.copyto(tv[r0:r1, c0:c1], -b * self.v_len32[q], where=m)
        # Footprint of a pixel on the surface (metres), for mip selection: grows with depth and
        # with grazing incidence (capped so grazing road pixels do not blur to nothing).
        # Normals in camera coordinates per surface (x, y, z rows), gathered per pixel: column 0
        # sky (zero), column 1 the ground, column q + 2 quad q.
        table = np.zeros((3, len(sc.normal) + 2), f32)
        table[:, 1] = R_cw[:, 1]
        if len(sc.normal):
            table[:, 2:] = (sc.normal @ R_cw.T).T
        surface = sid + 2
        n_x, n_y, n_z = (np.take(row, surface) for row in table)
        # d . n summed in the order of a sum over a length-3 axis, (x + y) + z: the same bits.
        rx, ry, rz = self.ray_xyz
        cosang = np.abs((rx * n_x + ry * n_y) + rz * n_z) / self.ray_norm
        footprint = depth * self.ray_norm / f32(self.hi.fx) / np.maximum(cosang, f32(0.25))
        return depth, sid, tu, tv, footprint

    # --- appearance ---------------------------------------------------------------------
    def _shade(self, depth, sid, tu, tv, footprint, pose) -> np.ndarray:
        H, W = sid.shape
        img = np.zeros((H, W, 3), np.float32)
        sc = self.scene
        # Sky: a vertical gradient over the world elevation of the ray.
        sky = sid == -2
        if sky.any():
            sky_idx = np.flatnonzero(sky)
            dw = np.take(self.rays.reshape(-1, 3), sky_idx, axis=0) @ pose[:3, :3].T
            elev = -dw[:, 1] / np.linalg.norm(dw, axis=1)
            t = np.clip(elev, 0, 1)[:, None]
            colour = (1 - t) * np.array([0.86, 0.88, 0.92]) + t * np.array([0.45, 0.62, 0.9])
            _rows(img.reshape(-1, 3))[sky_idx] = _rows(colour.astype(np.float32))
        f32 = np.float32
        # Surface pixels only (ground and quads), their attributes gathered from per-surface tables.
        # (np.take and whole-row views: the same gathers as fancy indexing, several times faster.)
        surf_idx = np.flatnonzero(sid.ravel() != -2)
        s = np.take(sid.ravel(), surf_idx) + 1  # 0: ground, q + 1: quad q
        tile_u, tile_v = np.take(self.surf_tile_u, s), np.take(self.surf_tile_v, s)
        texels_per_m = f32(textures.TILE) / tile_u
        level = np.floor(np.log2(np.maximum(np.take(footprint.ravel(), surf_idx) * texels_per_m, f32(1.0))))
        level = np.clip(np.nan_to_num(level, nan=0.0, posinf=0.0), 0, textures.MIP_LEVELS - 1).astype(np.int64)
        keys = np.take(self.surf_texture, s) * textures.MIP_LEVELS + level
        u_all, v_all = np.take(tu.ravel(), surf_idx) / tile_u, np.take(tv.ravel(), surf_idx) / tile_v
        cols = np.zeros((len(surf_idx), 3), np.float32)
        col_rows = _rows(cols)
        # One texture lookup per (texture, mip level): the pixels of each key, in raster order.
        # The keys are small: as int16 the stable sort is a radix sort (the same permutation).
        order = np.argsort(keys.astype(np.int16) if len(keys) and keys.max() < 2**15 else keys, kind="stable")
        for sel in np.split(order, np.flatnonzero(np.diff(np.take(keys, order))) + 1) if len(order) else []:
            key = int(keys[sel[0]])
            name = sc.texture_names[key // textures.MIP_LEVELS]
            rgb = textures.sample(name, key % textures.MIP_LEVELS, np.take(u_all, sel), np.take(v_all, sel))
            col_rows[sel] = _rows(np.ascontiguousarray(rgb, np.float32))
        cols *= np.take(self.surf_gain, s, axis=0)
        _rows(img.reshape(-1, 3))[surf_idx] = col_rows
        return img

    def render(self, pose: np.ndarray, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Render one frame.

        Args:
            pose: (4, 4) camera-to-world T_w_c.
            rng: generator for sensor noise (None: no noise).
        Returns:
            image (H, W, 3) uint8 RGB, and depth (H, W) float32 z-depth in metres (inf for sky)
            sampled at the pixel centre (exact for odd ``supersample``; for even factors the
            sub-ray just below-right of the centre).
        """
        depth, sid, tu, tv, fp = self.cast(pose)
        img = self._shade(depth, sid, tu, tv, fp, pose)
        if self.s > 1:
            img = cv2.resize(img, (self.camera.width, self.camera.height), interpolation=cv2.INTER_AREA)
            depth = depth[self.s // 2 :: self.s, self.s // 2 :: self.s]
        img = np.clip(img * self.app.exposure, 0.0, 1.0) ** self.app.gamma * 255.0
        if rng is not None and self.app.noise_std > 0:
            img = img + self.app.noise_std * rng.standard_normal(img.shape)
        return np.clip(np.round(img), 0, 255).astype(np.uint8), depth.astype(np.float32)
