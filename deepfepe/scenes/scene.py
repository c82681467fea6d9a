"""Street scenes made of textured planar rectangles laid out along a driving trajectory.

A scene is the infinite road plane ``y = ground_y`` (world y points down) plus a list of
parallelograms ``X = O + a U + b V`` with ``a, b`` in [0, 1]: kerbside pavements and kerbs,
lane markings, building facades with their end walls, and parked cars (boxes). Objects follow
the path at lateral offsets; an object is dropped where another stretch of the path passes
closer than its own offset (inner side of tight turns, loops), so the camera never drives
through geometry.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from scipy.spatial import cKDTree

from deepfepe.scenes.trajectory import path_samples


@dataclass
class Scene:
    """Planar geometry of one sequence.

    Attributes:
        ground_y: world y of the road plane (metres, y down).
        origin, U, V: (Q, 3) parallelogram corner and edge vectors (world, metres).
        texture: (Q,) index into ``texture_names``.
        tile_m: (Q, 2) metres covered by one texture tile along U and along V.
        u_offset: (Q,) texture offset along U in metres (keeps facades continuous).
        tint: (Q, 3) RGB multiplier.
        ground_texture: index of the road texture; ground_tile_m its tile size.
        texture_names: names understood by :mod:`deepfepe.scenes.textures`.
    """

    ground_y: float
    texture_names: list[str]
    ground_texture: int
    ground_tile_m: float
    origin: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    U: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    V: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    texture: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    tile_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    u_offset: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tint: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def normal(self) -> np.ndarray:
        """(Q, 3) unit normals U x V."""
        n = np.cross(self.U, self.V)
        return n / np.linalg.norm(n, axis=1, keepdims=True)


class _Builder:
    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def quad(self, o, u, v, tex: int, tile: tuple[float, float], uoff: float, tint) -> None:
        if np.linalg.norm(np.cross(u, v)) < 1e-8:
            return
        self.rows.append((np.asarray(o, float), np.asarray(u, float), np.asarray(v, float), tex, tile, uoff, np.asarray(tint, float)))

    def fill(self, scene: Scene) -> Scene:
        if self.rows:
            o, u, v, tex, tile, uoff, tint = zip(*self.rows)
            scene.origin, scene.U, scene.V = np.array(o), np.array(u), np.array(v)
            scene.texture = np.array(tex, np.int64)
            scene.tile_m = np.array(tile, float)
            scene.u_offset = np.array(uoff, float)
            scene.tint = np.array(tint, float)
        return scene


def _right(h: np.ndarray) -> np.ndarray:
    """Unit vectors (x, z) pointing to the right of headings ``h`` (..,) -> (.., 2)."""
    return np.stack([np.cos(h), -np.sin(h)], -1)


def _pieces(headings: np.ndarray, i0: int, i1: int, max_len: int, max_turn: float) -> list[tuple[int, int]]:
    """Split sample range [i0, i1] into runs that are nearly straight (for planar pieces)."""
    out = []
    a = i0
    while a < i1:
        b = a + 1
        while b < i1 and b - a < max_len and abs(headings[b] - headings[a]) < max_turn:
            b += 1
        out.append((a, b))
        a = b
    return out


def build_scene(poses: np.ndarray, render: Mapping[str, Any], rng: np.random.Generator) -> Scene:
    """Lay out a street scene around a trajectory.

    Args:
        poses: (N, 4, 4) camera-to-world poses of the sequence.
        render: ``domains.<name>.render`` parameters (scene, appearance, camera_height, max_depth).
        rng: the sequence's random generator.
    Returns:
        The scene; deterministic given ``rng``'s state.
    """
    sc, ap = render["scene"], render["appearance"]
    ground_y = float(render["camera_height"])
    spacing = 1.0
    pts, head = path_samples(poses, spacing, extend_back=20.0, extend_ahead=float(render["max_depth"]) + 20.0)
    head = np.unwrap(head)
    m = len(pts)
    tree = cKDTree(pts)

    names: list[str] = []

    def tex_id(name: str) -> int:
        if name not in names:
            names.append(name)
        return names.index(name)

    ground_tex = tex_id(str(rng.choice(ap["ground_textures"])))
    scene = Scene(ground_y=ground_y, texture_names=names, ground_texture=ground_tex,
                  ground_tile_m=float(rng.uniform(*ap["texture_scale"])))
    b = _Builder()

    def point(i: int, offset: float, y: float) -> np.ndarray:
        r = _right(head[i])
        xz = pts[i] + offset * r
        return np.array([xz[0], y, xz[1]])

    def clear(xz: np.ndarray, offset: float) -> bool:
        """True when no other stretch of path is closer to xz than |offset| - clearance."""
        d, _ = tree.query(xz)
        return bool(d >= abs(offset) - sc["clearance"])

    def strip(i0: int, i1: int, off: float, width: float, y: float, tex: int, tile: float, tint) -> None:
        """Flat strip from lateral offset off to off + width (signed), following the path."""
        for a, c in _pieces(head, i0, i1, 12, np.deg2rad(2.0)):
            p0 = point(a, off, y)
            p1 = point(c, off, y)
            r = _right(head[a])
            v = np.array([r[0], 0.0, r[1]]) * width
            if clear(pts[a] + (off + width) * r, off + width) and clear(pts[c] + (off + width) * r, off + width):
                b.quad(p0, p1 - p0, v, tex, (tile, tile), a * spacing, tint)

    lane_tint = (1.0, 1.0, 1.0)
    white = tex_id("noise")
    for side in (+1.0, -1.0):
        curb = rng.uniform(*sc["right_curb"]) if side > 0 else rng.uniform(*sc["road_half_width"])
        walk_tex = tex_id(str(rng.choice(ap["sidewalk_textures"])))
        walk_tile = float(rng.uniform(*ap["texture_scale"]))
        far = sc["setback"][1] + 3.0
        kerb_h = 0.12
        # Pavement at kerb height, and the vertical kerb face towards the road.
        strip(0, m - 1, side * curb, side * (far - curb), ground_y - kerb_h, walk_tex, walk_tile, (0.85, 0.85, 0.82))
        for a, c in _pieces(head, 0, m - 1, 12, np.deg2rad(2.0)):
            p0, p1 = point(a, side * curb, ground_y), point(c, side * curb, ground_y)
            b.quad(p0, p1 - p0, np.array([0.0, -kerb_h, 0.0]), white, (1.0, 1.0), 0.0, (0.7, 0.7, 0.7))
        # Buildings: runs of facade pieces at a constant setback, with end walls.
        s = float(rng.uniform(0.0, 10.0))
        while s < (m - 1) * spacing:
            length = rng.uniform(*sc["building_length"])
            setback = rng.uniform(*sc["setback"])
            height = rng.uniform(*sc["building_height"])
            tex = tex_id(str(rng.choice(ap["facade_textures"])))
            tile = float(rng.uniform(*ap["texture_scale"]))
            tint = rng.uniform(0.6, 1.0, 3)
            i0, i1 = int(s / spacing), min(m - 1, int((s + length) / spacing))
            uoff = 0.0
            for a, c in _pieces(head, i0, i1, 8, np.deg2rad(1.5)):
                p0, p1 = point(a, side * setback, ground_y), point(c, side * setback, ground_y)
                if clear(p0[[0, 2]], setback) and clear(p1[[0, 2]], setback):
                    b.quad(p0, p1 - p0, np.array([0.0, -height, 0.0]), tex, (tile, tile), uoff, tint)
                uoff += float(np.linalg.norm(p1 - p0))
            depth = 8.0
            for i in (i0, i1):
                p0 = point(i, side * setback, ground_y)
                p1 = point(i, side * (setback + depth), ground_y)
                if clear(p0[[0, 2]], setback):
                    b.quad(p0, p1 - p0, np.array([0.0, -height, 0.0]), tex, (tile, tile), 0.0, tint * 0.8)
            s += length + rng.uniform(*sc["building_gap"])
        # Parked cars on the pavement edge.
        s = float(rng.uniform(*sc["car_spacing"]))
        while s < (m - 1) * spacing:
            i = int(s / spacing)
            off = side * (curb + 1.2)
            centre = point(i, off, ground_y)
            fwd = np.array([np.sin(head[i]), 0.0, np.cos(head[i])])
            rgt = np.array([np.cos(head[i]), 0.0, -np.sin(head[i])])
            L, W, H = rng.uniform(3.8, 4.8), rng.uniform(1.6, 1.9), rng.uniform(1.3, 1.7)
            body = rng.uniform(0.15, 0.95, 3)
            c0 = centre - fwd * L / 2 - rgt * W / 2
            corners = [c0, c0 + fwd * L, c0 + rgt * W, c0 + fwd * L + rgt * W]
            if all(clear(c[[0, 2]], abs(off) - W / 2) for c in corners):
                up = np.array([0.0, -H, 0.0])
                ctex = tex_id("noise")
                b.quad(c0, fwd * L, up, ctex, (2.0, 2.0), 0.0, body)
                b.quad(c0 + rgt * W, fwd * L, up, ctex, (2.0, 2.0), 0.0, body)
                b.quad(c0, rgt * W, up, ctex, (2.0, 2.0), 0.0, body * 0.7)
                b.quad(c0 + fwd * L, rgt * W, up, ctex, (2.0, 2.0), 0.0, body * 0.7)
                b.quad(c0 + up, fwd * L, rgt * W, ctex, (2.0, 2.0), 0.0, body * 1.1)
            s += rng.uniform(*sc["car_spacing"])
    # Dashed centre line 1.75 m left of the camera path, solid edge line near the right kerb.
    dash_len, gap = 3.0, 6.0
    s = 0.0
    while s + dash_len < (m - 1) * spacing:
        i0, i1 = int(s / spacing), int((s + dash_len) / spacing)
        p0, p1 = point(i0, -1.75, ground_y - 0.005), point(i1, -1.75, ground_y - 0.005)
        r = _right(head[i0])
        if clear(pts[i0] - 1.9 * r, 1.9):
            b.quad(p0, p1 - p0, np.array([r[0], 0.0, r[1]]) * 0.15, white, (4.0, 4.0), 0.0, (2.2, 2.2, 2.1))
        s += dash_len + gap
    return b.fill(scene)
