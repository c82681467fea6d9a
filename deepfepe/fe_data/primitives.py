"""Synthetic-shape primitives: one random image with exact corner labels per call (:func:`draw_shape`).

Nine primitives (``PRIMITIVES``): lines (<= 10), one polygon (<= 8 sides), multiple polygons
(<= 30), ellipses (<= 20), a star (<= 6 branches), a checkerboard (<= 7x7 cells), stripes
(<= 13), a box ("cube") and Gaussian noise. Ellipses and noise are the negative classes: they
have no keypoints. Every count above is an upper bound; counts, sizes, positions, orientations
and grey levels are random.

Rendering: each image is drawn ``upscale`` times larger than its output size on a smooth random
background (low-frequency noise plus blurred blobs whose grey range is known), with cv2's
antialiased fills at 1/16 big-pixel precision; outlines are inset by the fill's measured
overshoot so the drawn edges lie on the labelled geometry. Every shape's grey level differs by
>= ``MIN_CONTRAST`` from the whole background range and from every shape it overlaps or touches,
so each label is a real intensity corner. The big image is Gaussian-blurred (sigma in output px,
U(0.5, 1) by default) and reduced with ``INTER_AREA``; images must be at least 16x16.

Keypoints: polygon vertices; both ends of each line (lines never cross); a star's centre and
tips; every grid corner of the checkerboard (inner X-, rim T- and outer L-junctions); the ends
of every stripe boundary; the box's 7 visible vertices. Multiple polygons may overlap: a vertex
with a later polygon within 2 output px is dropped and visible edge crossings are added as
junctions. Ellipses (kept apart) and noise have none.

Coordinates: (x, y) with OpenCV's pixel-centre convention (integer coordinates are pixel
centres) in both images, so a big-image point maps to the output as
``x_out = (x_big + 0.5) / upscale - 0.5``. Keypoints are kept only at least ``KEYPOINT_MARGIN``
px inside the outermost pixel centres.

The dataset built from these images is :mod:`deepfepe.fe_data.shapes`.
"""
from __future__ import annotations

from typing import Callable, Sequence

import cv2
import numpy as np

PRIMITIVES: tuple[str, ...] = (
    "lines", "polygon", "multiple_polygons", "ellipses", "star",
    "checkerboard", "stripes", "cube", "gaussian_noise",
)
MIN_CONTRAST = 40  # grey levels between a shape and anything it is drawn against
KEYPOINT_MARGIN = 1.0  # output px between a kept keypoint and the outermost pixel centres
SHIFT = 4  # fixed-point bits for cv2 drawing: vertices at 1/16 big-pixel precision
_ONE = float(1 << SHIFT)
AA_GROWTH = 0.65  # big px by which cv2's LINE_AA fill overshoots an outline (see _fill)
_MIN_TURN = np.deg2rad(25.0)  # flatter polygon vertices are no detectable corner: removed
_MAX_TURN = np.deg2rad(160.0)  # sharper spikes blur into a line end: polygon resampled

Array = np.ndarray
Band = tuple[float, float]




# ----------------------------------------------------------------------------- low-level drawing


def big_to_output(pts_big: Array, upscale: int) -> Array:
    """Big-image (x, y) (..., 2) to output-image coordinates, pixel centres at integers."""
    return (np.asarray(pts_big, np.float64) + 0.5) / upscale - 0.5


def _fixed(pts: Array) -> Array:
    """(N, 2) float big-image points as cv2 fixed-point int32 (N, 1, 2) for ``shift=SHIFT``."""
    return np.round(np.asarray(pts, np.float64) * _ONE).astype(np.int32).reshape(-1, 1, 2)


def _inset(pts: Array, delta: float) -> Array:
    """Polygon (N, 2) with every edge moved ``delta`` towards the inside (mitred vertices)."""
    e = np.roll(pts, -1, axis=0) - pts
    area2 = float(np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1]))
    if abs(area2) < 1e-9:
        return pts
    n = np.sign(area2) * np.c_[-e[:, 1], e[:, 0]] / np.linalg.norm(e, axis=1, keepdims=True)
    n_in, n_out = np.roll(n, 1, axis=0), n  # normals of the edges entering / leaving each vertex
    return pts + delta * (n_in + n_out) / (1.0 + (n_in * n_out).sum(1, keepdims=True))


def _fill(img: Array, pts: Array, value: float, aa: bool = True) -> None:
    """Fill the polygon (N, 2) big-image (x, y) into ``img`` (Hb, Wb) in place.

    cv2's antialiased fill covers ~AA_GROWTH px beyond the true outline (measured: its
    coverage area matches the outline grown by 0.62-0.71 px at any edge angle), which would
    push sharp corners outwards of their labels; drawing the inset outline cancels it. (cv2
    antialiases along x only: near-horizontal edges land on the nearest big-image row, an
    error of <= 0.5 / upscale output px.)
    """
    if aa:
        pts = _inset(np.asarray(pts, np.float64), AA_GROWTH)
    cv2.fillPoly(img, [_fixed(pts)], float(value), cv2.LINE_AA if aa else cv2.LINE_8, SHIFT)


def _fill_layer(canvas: Array, outline: Array, base: float, parts: Sequence[tuple[Array, float]]) -> None:
    """Draw a multi-coloured object with one antialiased outline onto ``canvas`` in place.

    The object (``base`` level, then ``parts`` painted in order) is built on its own layer and
    composited through the coverage of ``outline`` (N, 2). Painting parts that share edges
    straight onto the canvas would let the background leak into their common edge pixels and
    re-blend the outline once per part.
    """
    x0, y0 = np.maximum(np.floor(outline.min(0)).astype(int) - 2, 0)
    x1, y1 = np.minimum(np.ceil(outline.max(0)).astype(int) + 3, canvas.shape[::-1])
    if x1 <= x0 or y1 <= y0:
        return
    off = np.array([x0, y0], np.float64)
    layer = np.full((y1 - y0, x1 - x0), base, np.uint8)
    for pts, value in parts:
        _fill(layer, pts - off, value)
    cover = np.zeros_like(layer)
    _fill(cover, outline - off, 255)
    a = cover.astype(np.float32) / 255.0
    roi = canvas[y0:y1, x0:x1]
    roi[...] = np.rint(a * layer + (1.0 - a) * roi).astype(np.uint8)


def _segment_quad(p: Array, q: Array, thickness: float, back: float = 0.0) -> Array:
    """Rectangle (4, 2) around segment p->q, flat ends (so p and q are the end centres).

    ``back`` extends it behind p, so star branches overlap fully at the centre.
    """
    d = (q - p) / np.linalg.norm(q - p)
    n = np.array([-d[1], d[0]]) * thickness / 2
    p0 = p - d * back
    return np.stack([p0 + n, q + n, q - n, p0 - n])


def _pick_colours(rng: np.random.Generator, band: Band, n: int, avoid: Sequence[float] = (),
                  mutual: bool = True, tries: int = 64) -> list[int] | None:
    """n grey levels >= MIN_CONTRAST from the background range ``band`` and from ``avoid``.

    With ``mutual`` the n levels also differ from each other (faces of a cube); otherwise only
    from their predecessor (neighbouring stripes). None when random greedy picks keep failing.
    """
    levels = np.arange(256)
    base = (levels < band[0] - MIN_CONTRAST) | (levels > band[1] + MIN_CONTRAST)
    for a in avoid:
        base &= np.abs(levels - a) >= MIN_CONTRAST
    for _ in range(tries):
        ok, out = base.copy(), []
        for _k in range(n):
            cand = np.flatnonzero(ok)
            if cand.size == 0:
                break
            c = int(rng.choice(cand))
            out.append(c)
            near = np.abs(levels - c) < MIN_CONTRAST
            ok = ok & ~near if mutual else base & ~near
        if len(out) == n:
            return out
    return None


def _background(rng: np.random.Generator, big_hw: tuple[int, int]) -> tuple[Array, Band]:
    """Smooth random background (Hb, Wb) uint8 and its exact (min, max) grey range.

    Low-frequency noise plus blurred blobs, computed at 1/4 resolution (it is smooth anyway),
    normalised to a random amplitude <= 20 around a random mean so shapes can out-contrast it.
    """
    Hb, Wb = big_hw
    h, w = max(4, Hb // 4), max(4, Wb // 4)
    gh, gw = (int(v) for v in rng.integers(2, 6, size=2))
    field = cv2.resize(rng.standard_normal((gh, gw)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    blobs = np.zeros((h, w), np.float32)
    for _ in range(int(rng.integers(0, 16))):
        r = max(1, int(rng.uniform(0.05, 0.2) * min(h, w)))
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(blobs, centre, r, float(rng.uniform(-1.5, 1.5)), -1)
    field += cv2.GaussianBlur(blobs, (0, 0), 0.06 * min(h, w) + 1.0)
    field -= field.mean()
    field /= max(float(np.abs(field).max()), 1e-6)
    amp = rng.uniform(3.0, 20.0)
    mean = rng.uniform(amp, 255.0 - amp)
    # Quantise at low resolution: bilinear upsampling stays within the small image's range.
    small = np.clip(np.rint(mean + amp * field), 0, 255).astype(np.uint8)
    img = cv2.resize(small, (Wb, Hb), interpolation=cv2.INTER_LINEAR)
    return img, (float(small.min()), float(small.max()))


def _finish(big: Array, kps_big: Array, size: tuple[int, int], upscale: int, blur_sigma: float) -> tuple[Array, Array]:
    """Blur (sigma in output px), INTER_AREA-reduce and map/filter keypoints to the output.

    Args:
        big: (H * upscale, W * upscale) uint8 drawing.
        kps_big: (K, 2) big-image (x, y).
        size: output (H, W).
    Returns:
        image (H, W) uint8 and keypoints (K', 2) float32, those at least KEYPOINT_MARGIN px
        inside the outermost pixel centres.
    """
    H, W = size
    if blur_sigma > 0:
        big = cv2.GaussianBlur(big, (0, 0), blur_sigma * upscale, borderType=cv2.BORDER_REFLECT)
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA) if upscale > 1 else big
    kps = big_to_output(np.asarray(kps_big, np.float64).reshape(-1, 2), upscale)
    m = KEYPOINT_MARGIN
    keep = (kps[:, 0] >= m) & (kps[:, 0] <= W - 1 - m) & (kps[:, 1] >= m) & (kps[:, 1] <= H - 1 - m)
    return img, kps[keep].astype(np.float32)


# ----------------------------------------------------------------------------- geometry helpers


def _apply_h(Hm: Array, pts: Array) -> Array:
    """Apply a 3x3 homography to (N, 2) points."""
    ph = np.c_[pts, np.ones(len(pts))] @ Hm.T
    return ph[:, :2] / ph[:, 2:]


def _seg_intersection(a: Array, b: Array, c: Array, d: Array) -> tuple[float, float] | None:
    """Parameters (s, t) in (0, 1)^2 where a + s(b-a) = c + t(d-c), or None (no proper crossing)."""
    r, q = b - a, d - c
    den = r[0] * q[1] - r[1] * q[0]
    if abs(den) < 1e-12:
        return None
    w = c - a
    s = (w[0] * q[1] - w[1] * q[0]) / den
    t = (w[0] * r[1] - w[1] * r[0]) / den
    return (s, t) if 0 < s < 1 and 0 < t < 1 else None


def _point_seg_dist(p: Array, a: Array, b: Array) -> float:
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0, 1)
    return float(np.linalg.norm(p - (a + t * ab)))


def _seg_dist(a: Array, b: Array, c: Array, d: Array) -> float:
    """Distance between segments ab and cd (0 when they cross)."""
    if _seg_intersection(a, b, c, d) is not None:
        return 0.0
    return min(_point_seg_dist(a, c, d), _point_seg_dist(b, c, d), _point_seg_dist(c, a, b), _point_seg_dist(d, a, b))


def _turn_angles(pts: Array) -> Array:
    """Turning angle (N,) at each vertex of a closed polygon (N, 2): 0 = straight, pi = reversal."""
    e_in = pts - np.roll(pts, 1, axis=0)
    e_out = np.roll(pts, -1, axis=0) - pts
    cos = (e_in * e_out).sum(1) / (np.linalg.norm(e_in, axis=1) * np.linalg.norm(e_out, axis=1) + 1e-12)
    return np.arccos(np.clip(cos, -1, 1))


def _random_polygon(rng: np.random.Generator, centre: Array, radius: float, max_sides: int, min_edge: float) -> Array:
    """Simple star-shaped polygon (n, 2), 3 <= n <= max_sides, every vertex a clear corner.

    Vertices at jittered even angles and random radii (so it is simple); vertices too flat to
    be corners or too close to a neighbour are removed, too-sharp spikes cause a resample.
    """
    for _ in range(100):
        n = int(rng.integers(3, max_sides + 1))
        ang = rng.uniform(0, 2 * np.pi) + 2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
        rad = radius * rng.uniform(0.5, 1.0, n)
        pts = centre + rad[:, None] * np.c_[np.cos(ang), np.sin(ang)]
        while len(pts) > 3:
            turn = _turn_angles(pts)
            edge = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1)
            if turn.min() < _MIN_TURN:
                pts = np.delete(pts, int(turn.argmin()), axis=0)
            elif edge.min() < min_edge:
                i = int(edge.argmin())  # drop the flatter end of the short edge
                pts = np.delete(pts, i if turn[i] < turn[(i + 1) % len(pts)] else (i + 1) % len(pts), axis=0)
            else:
                break
        turn = _turn_angles(pts)
        edge = np.linalg.norm(np.roll(pts, -1, axis=0) - pts, axis=1)
        if turn.min() >= _MIN_TURN and turn.max() <= _MAX_TURN and edge.min() >= min_edge:
            return pts
    raise RuntimeError("could not sample a valid polygon")  # not reached for sane parameters


def _place_board(rng: np.random.Generator, big_hw: tuple[int, int], w_units: float, h_units: float,
                 min_unit: float, max_unit: float, margin: float, perturb: float = 0.12) -> Array | None:
    """Random homography (3, 3) from board units [0, w_units] x [0, h_units] into the image.

    The board becomes a randomly rotated rectangle (unit size in [min_unit, max_unit] big px)
    whose corners are jittered by <= ``perturb`` x its shorter side (a mild perspective); the
    whole board stays ``margin`` px inside the image. None if it cannot fit at ``min_unit``.
    """
    Hb, Wb = big_hw
    th = rng.uniform(-np.pi, np.pi)
    c, s = abs(np.cos(th)), abs(np.sin(th))
    grow = 1 + 2 * perturb
    fit = min((Wb - 2 * margin) / (grow * (c * w_units + s * h_units)),
              (Hb - 2 * margin) / (grow * (s * w_units + c * h_units)))
    if fit < min_unit:
        return None
    unit = rng.uniform(min_unit, min(fit, max_unit))
    w, h = w_units * unit, h_units * unit
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    rect = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]]) @ rot.T
    ex, ey = grow * (c * w + s * h) / 2, grow * (s * w + c * h) / 2
    centre = np.array([rng.uniform(margin + ex, Wb - margin - ex), rng.uniform(margin + ey, Hb - margin - ey)])
    jitter = rng.uniform(-1, 1, (4, 2)) * perturb * min(w, h) / np.sqrt(2)  # |jitter| <= perturb * side
    dst = centre + rect + jitter
    src = np.array([[0, 0], [w_units, 0], [w_units, h_units], [0, h_units]], np.float64)
    return cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32)).astype(np.float64)


# ----------------------------------------------------------------------------- occlusion-aware stack


def _paint_polygon(canvas: Array, labels: Array, pts: Array, colour: float, label: int) -> None:
    """Draw polygon ``label`` (>= 1, in drawing order) on canvas (antialiased) and label map (hard)."""
    _fill(canvas, pts, colour, aa=True)
    _fill(labels, pts, label, aa=False)


def _stack_keypoints(labels: Array, polys: Sequence[Array], radius: float) -> Array:
    """Visible corners (K, 2) of polygons painted in order onto ``labels`` (polys[k] is label k+1).

    A vertex of polygon j survives if no later polygon comes within ``radius`` (square window
    in the label map); a crossing of the edges of polygons i < j is a junction that survives
    if, within ``radius``, nothing but j and polygons drawn no later than i (or background) is
    visible, it is not within ``radius`` of a vertex of i or j, and the edges cross at >= 25 deg.
    """
    Hb, Wb = labels.shape
    r = int(np.ceil(radius))

    def window(p: Array) -> Array:
        x, y = int(round(p[0])), int(round(p[1]))
        return labels[max(0, y - r):min(Hb, y + r + 1), max(0, x - r):min(Wb, x + r + 1)]

    out = []
    for j, P in enumerate(polys, start=1):
        for v in P:
            win = window(v)
            if win.size and win.max() <= j:
                out.append(v)
        for i, Q in enumerate(polys[: j - 1], start=1):
            if (P.min(0) > Q.max(0)).any() or (Q.min(0) > P.max(0)).any():
                continue  # bounding boxes apart
            verts = np.r_[P, Q]
            for a, b in zip(Q, np.roll(Q, -1, axis=0)):
                for c, d in zip(P, np.roll(P, -1, axis=0)):
                    st = _seg_intersection(a, b, c, d)
                    if st is None:
                        continue
                    u, w = (b - a) / np.linalg.norm(b - a), (d - c) / np.linalg.norm(d - c)
                    if abs(u[0] * w[1] - u[1] * w[0]) < np.sin(_MIN_TURN):
                        continue  # grazing crossing: reads as an edge, not a corner
                    p = a + st[0] * (b - a)
                    if np.linalg.norm(verts - p, axis=1).min() < radius:
                        continue
                    win = window(p)
                    if win.size and np.all((win <= i) | (win == j)):
                        out.append(p)
    return np.asarray(out, np.float64).reshape(-1, 2)


# ----------------------------------------------------------------------------- primitives
# Each drawer paints onto the big canvas (Hb, Wb) uint8 in place and returns big-image corners
# (K, 2). ``band`` is the background's grey range, ``u`` the upscale factor.

Drawer = Callable[[np.random.Generator, Array, Band, int], Array]


def _draw_lines(rng: np.random.Generator, canvas: Array, band: Band, u: int) -> Array:
    """Up to 10 non-crossing thick segments; keypoints are their (flat) ends.

    Segments keep clear of each other, so no junctions arise and no end is occluded.
    """
    Hb, Wb = canvas.shape
    s = min(Hb, Wb)
    n = int(rng.integers(1, 11))
    segs: list[tuple[Array, Array, float]] = []
    for _ in range(40 * n):
        if len(segs) == n:
            break
        p = rng.uniform([0, 0], [Wb, Hb])
        ang = rng.uniform(0, 2 * np.pi)
        q = p + rng.uniform(0.12, 0.5) * s * np.array([np.cos(ang), np.sin(ang)])
        if not (0 <= q[0] < Wb and 0 <= q[1] < Hb):
            continue
        t = rng.uniform(1.5, 3.0) * u
        if all(_seg_dist(p, q, a, b) > (t + ta) / 2 + 3 * u for a, b, ta in segs):
            segs.append((p, q, t))
    kps = []
    for p, q, t in segs:
        _fill(canvas, _segment_quad(p, q, t), _pick_colours(rng, band, 1)[0])
        kps += [p, q]
    return np.asarray(kps, np.float64).reshape(-1, 2)


def _draw_polygon(rng: np.random.Generator, canvas: Array, band: Band, u: int) -> Array:
    """One polygon with <= 8 sides; keypoints are its vertices."""
    Hb, Wb = canvas.shape
    s = min(Hb, Wb)
    radius = rng.uniform(0.15, 0.45) * s
    centre = rng.uniform([0.5 * radius, 0.5 * radius], [Wb - 0.5 * radius, Hb - 0.5 * radius])
    pts = _random_polygon(rng, centre, radius, 8, min_edge=max(0.25 * radius, min(3 * u, 0.5 * radius)))
    _fill(canvas, pts, _pick_colours(rng, band, 1)[0])
    return pts


def _draw_multiple_polygons(rng: np.random.Generator, canvas: Array, band: Band, u: int) -> Array:
    """2..30 overlapping polygons; keypoints are visible vertices and edge-crossing junctions.

    Each polygon's level differs from the background and from every earlier polygon it
    overlaps or comes near, so all visible edges have contrast; a polygon with no such level
    left is skipped.
    """
    Hb, Wb = canvas.shape
    s = min(Hb, Wb)
    n = int(rng.integers(2, 31))
    r_max = max(0.3 * s / np.sqrt(n), 10.0 * u)
    radius = 2.0 * u  # neighbourhood that must be free of later shapes, big px
    labels = np.zeros((Hb, Wb), np.uint8)
    polys, colours = [], []
    kernel = np.ones((2 * int(radius) + 1,) * 2, np.uint8)
    for _ in range(n):
        R = rng.uniform(0.5, 1.0) * r_max
        centre = rng.uniform([0, 0], [Wb, Hb])
        pts = _random_polygon(rng, centre, R, 8, min_edge=max(0.25 * R, 3 * u))
        # Labels of the earlier polygons under (or within ``radius`` of) the new one.
        x0, y0 = np.floor(pts.min(0) - radius - 1).astype(int)
        x1, y1 = np.ceil(pts.max(0) + radius + 1).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, Wb), min(y1, Hb)
        if x1 <= x0 or y1 <= y0:
            continue
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        _fill(mask, pts - [x0, y0], 1, aa=False)
        under = np.unique(labels[y0:y1, x0:x1][cv2.dilate(mask, kernel) > 0])
        picked = _pick_colours(rng, band, 1, avoid=[colours[k - 1] for k in under if k > 0])
        if picked is None:
            continue
        polys.append(pts)
        colours.append(picked[0])
        _paint_polygon(canvas, labels, pts, picked[0], len(polys))
    return _stack_keypoints(labels, polys, radius)


def _draw_ellipses(rng: np.random.Generator, canvas: Array, band: Band, u: int) -> Array:
    """Up to 20 non-overlapping ellipses; no keypoints (and no junctions, as they never touch)."""
    Hb, Wb = canvas.shape
    s = min(Hb, Wb)
    n = int(rng.integers(1, 21))
    placed: list[tuple[Array, float]] = []
    for _ in range(40 * n):
        if len(placed) == n:
            break
        a = rng.uniform(0.04, 0.2) * s  # semi-major axis
        b = max(a * rng.uniform(0.4, 1.0), 4.0 * u)  # blunt ends: no corner-like tips
        a = max(a, b)
        c = rng.uniform([0, 0], [Wb, Hb])
        if any(np.linalg.norm(c - c2) < a + a2 + 3 * u for c2, a2 in placed):
            continue
        placed.append((c, a))
        ang = rng.uniform(0, 180)
        centre = tuple(int(v) for v in np.round(c * _ONE))
        axes = tuple(int(round((v - AA_GROWTH) * _ONE)) for v in (a, b))  # inset as in _fill
        cv2.ellipse(canvas, centre, axes, ang, 0, 360, float(_pick_colours(rng, band, 1)[0]), -1, cv2.LINE_AA, SHIFT)
    return np.zeros((0, 2))


def _draw_star(rng: np.random.Generator, canvas: Array, band: Band, u: int) -> Array:
    """3..6 thick branches from a common centre; keypoints are the centre and the tips."""
    Hb, Wb = canvas.shape
    s = min(Hb, Wb)
    n = int(rng.integers(3, 7))
    centre = rng.uniform([0.2 * Wb, 0.2 * Hb], [0.8 * Wb, 0.8 * Hb])
    R = rng.uniform(0.2, 0.45) * s
    t = rng.uniform(1.5, 3.0) * u
    ang = rng.uniform(0, 2 * np.pi) + 2 * np.pi * (np.arange(n) + rng.uniform(-0.2, 0.2, n)) / n
    tips = centre + (R * rng.uniform(0.5, 1.0, n))[:, None] * np.c_[np.cos(ang), np.sin(ang)]
    colour = _pick_colours(rng, band, 1)[0]
    for tip in tips:
        _fill(canvas, _segment_quad(centre, tip, t, back=t / 2), colour)
    return np.r_[centre[None], tips]


def _draw_checkerboard(rng: np.random.Generator, canvas: Array, band: Band, u: int) -> Array:
    """A board of <= 7x7 cells under a random homography; keypoints are all grid corners.

    Both cell levels out-contrast the background, so outer corners and edge T-junctions are
    corners too. Cells are drawn by mapping their corners with the same H used for the labels
    (a homography maps straight edges to straight edges, so this equals warping the board).
    """
    Hb, Wb = canvas.shape
    s = min(Hb, Wb)
    for _ in range(200):
        rows, cols = (int(v) for v in rng.integers(2, 8, size=2))
        Hm = _place_board(rng, (Hb, Wb), cols, rows, 0.08 * s, 0.25 * s, margin=2.5 * u)
        if Hm is not None:
            break
    else:
        raise ValueError(f"image of {Hb // u}x{Wb // u} px is too small for a checkerboard")
    gx, gy = np.meshgrid(np.arange(cols + 1), np.arange(rows + 1))
    grid = _apply_h(Hm, np.c_[gx.ravel(), gy.ravel()].astype(np.float64)).reshape(rows + 1, cols + 1, 2)
    c1, c2 = _pick_colours(rng, band, 2)
    cells = [(grid[[i, i, i + 1, i + 1], [j, j + 1, j + 1, j]], c2)
             for i in range(rows) for j in range(cols) if (i + j) % 2]
    _fill_layer(canvas, grid[[0, 0, -1, -1], [0, -1, -1, 0]], c1, cells)
    return grid.reshape(-1, 2)


def _draw_stripes(rng: np.random.Generator, canvas: Array, band: Band, u: int) -> Array:
    """2..13 adjacent stripes on a board under a random homography; keypoints are the stripes'
    end corners (each boundary meets the board's two ends: 2 (k + 1) points)."""
    Hb, Wb = canvas.shape
    s = min(Hb, Wb)
    k = int(rng.integers(2, 14))
    for attempt in range(200):
        k = max(2, k - (attempt > 0 and attempt % 4 == 0))  # fewer stripes when they keep not fitting
        widths = rng.uniform(1.0, 2.0, k)
        length = rng.uniform(3.0, 8.0)
        Hm = _place_board(rng, (Hb, Wb), float(widths.sum()), length, 0.07 * s, 0.2 * s, margin=2.5 * u)
        if Hm is not None:
            break
    else:
        raise ValueError(f"image of {Hb // u}x{Wb // u} px is too small for stripes")
    xs = np.r_[0.0, np.cumsum(widths)]
    top = _apply_h(Hm, np.c_[xs, np.zeros_like(xs)])
    bottom = _apply_h(Hm, np.c_[xs, np.full_like(xs, length)])
    colours = _pick_colours(rng, band, k, mutual=False)  # each differs from its left neighbour
    # Painter's order: stripe j spans boundary j to the board's end, so each shared edge is
    # antialiased once, against the previous stripe.
    parts = [(np.stack([top[j], top[-1], bottom[-1], bottom[j]]), colours[j]) for j in range(1, k)]
    _fill_layer(canvas, np.stack([top[0], top[-1], bottom[-1], bottom[0]]), colours[0], parts)
    return np.r_[top, bottom]


def _draw_cube(rng: np.random.Generator, canvas: Array, band: Band, u: int) -> Array:
    """A randomly rotated box, orthographic view with three faces visible; keypoints are its 7
    visible vertices (the 6 silhouette vertices and the central Y-junction), never the hidden one."""
    Hb, Wb = canvas.shape
    s = min(Hb, Wb)
    while True:  # rotation with all three visible faces clearly facing the camera (no slivers)
        q = rng.standard_normal(4)
        w, x, y, z = q / np.linalg.norm(q)
        Rm = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                       [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                       [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        if np.abs(Rm[2]).min() >= 0.3:
            break
    half = rng.uniform(0.12, 0.25) * s * rng.uniform(0.6, 1.0, 3)
    vis = -np.sign(Rm[2])  # camera looks along +z: the face at sign*half_k faces it if sign*R[2,k] < 0
    corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], np.float64)
    proj = (corners * half) @ Rm[:2].T
    lo, hi = proj.min(0), proj.max(0)
    margin = 2.5 * u
    scale = min(1.0, (Wb - 2 * margin) / (hi[0] - lo[0]), (Hb - 2 * margin) / (hi[1] - lo[1]))
    proj, lo, hi = proj * scale, lo * scale, hi * scale
    centre = rng.uniform([margin - lo[0], margin - lo[1]], [Wb - margin - hi[0], Hb - margin - hi[1]])
    proj += centre
    colours = _pick_colours(rng, band, 3)
    faces = []
    for axis in range(3):
        i, j = [a for a in range(3) if a != axis]
        face = []
        for si, sj in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            c = np.zeros(3)
            c[axis], c[i], c[j] = vis[axis], si, sj
            face.append(proj[int(np.flatnonzero((corners == c).all(1))[0])])
        faces.append((np.array(face), colours[axis]))
    visible = (corners == vis).any(1)  # on at least one visible face
    hull = cv2.convexHull(proj[visible].astype(np.float32)).reshape(-1, 2).astype(np.float64)
    _fill_layer(canvas, hull, colours[0], faces[1:])  # silhouette = hull of the visible vertices
    return proj[visible]


_DRAWERS: dict[str, Drawer] = {
    "lines": _draw_lines, "polygon": _draw_polygon, "multiple_polygons": _draw_multiple_polygons,
    "ellipses": _draw_ellipses, "star": _draw_star, "checkerboard": _draw_checkerboard,
    "stripes": _draw_stripes, "cube": _draw_cube,
}


# ----------------------------------------------------------------------------- public API


def draw_shape(primitive: str, rng: np.random.Generator, size: tuple[int, int], upscale: int = 4,
               blur_sigma: float | None = None) -> tuple[Array, Array]:
    """Draw one random image of a primitive.

    Args:
        primitive: one of PRIMITIVES.
        rng: source of all randomness (the image is a pure function of its state).
        size: output (H, W).
        upscale: drawing happens at (H * upscale, W * upscale).
        blur_sigma: Gaussian blur in output px, applied before the reduction; None draws it
            from U(0.5, 1.0).
    Returns:
        image (H, W) uint8 and keypoints (K, 2) float32 (x, y) in output pixels, integer
        coordinates at pixel centres; K = 0 for ellipses and gaussian_noise.
    """
    if primitive not in PRIMITIVES:
        raise ValueError(f"unknown primitive {primitive!r}; expected one of {PRIMITIVES}")
    H, W = (int(v) for v in size)
    if H < 16 or W < 16 or int(upscale) != upscale or upscale < 1:
        raise ValueError(f"need size >= 16x16 and an integer upscale >= 1, got size={size}, upscale={upscale}")
    u = int(upscale)
    canvas, band = _background(rng, (H * u, W * u))
    if primitive == "gaussian_noise":
        kps = np.zeros((0, 2))
    else:
        kps = _DRAWERS[primitive](rng, canvas, band, u)
    sigma = rng.uniform(0.5, 1.0) if blur_sigma is None else float(blur_sigma)
    img, kps = _finish(canvas, kps, (H, W), u, sigma)
    if primitive == "gaussian_noise":
        # Added at output resolution: noise drawn large would be averaged away by the reduction.
        noise = rng.normal(0.0, rng.uniform(10.0, 50.0), (H, W))
        img = np.clip(np.rint(img + noise), 0, 255).astype(np.uint8)
    return img, kps
