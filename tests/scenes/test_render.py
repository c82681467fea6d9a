"""The renderer's ground truth: photometric consistency under the true pose, KITTI-like motion,
anti-aliasing without a shift, and byte-identical output for the same seed."""
from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfepe.config import validate
from deepfepe.sequences.kitti import load_sequence
from deepfepe.scenes.render import Appearance, Camera, Renderer
from deepfepe.scenes.synth import make_renderer, render_sequence
from deepfepe.scenes.trajectory import MotionParams, generate_trajectory


def _short(params: dict, tmp_path: Path, frames: int = 8, supersample: int = 1, noise: float = 0.0) -> dict:
    params["profile"] = "t"
    r = params["domains"]["synth-kitti"]["render"]
    r["frames"]["test"] = frames
    r["supersample"] = supersample
    r["appearance"]["noise_std"] = noise
    return validate(params)


@pytest.fixture
def rendered(ci_params, tmp_path, monkeypatch):
    """A short noise-free, non-anti-aliased test sequence written to disk and reloaded."""
    monkeypatch.chdir(tmp_path)
    p = _short(ci_params, tmp_path)
    render_sequence(p, "synth-kitti", "09", progress=False)
    seq = load_sequence(tmp_path / "data/t/scenes/synth-kitti", "09")
    renderer, poses, _ = make_renderer(p["domains"]["synth-kitti"], "09")
    return seq, renderer, poses


def _warp_error(seq, renderer, i: int, j: int, T_i: np.ndarray, T_j: np.ndarray) -> tuple[float, int]:
    """Median |I_j - warp(I_i)| over pixels of j visible (unoccluded) in i, given poses."""
    K = seq.K
    img_i = seq.image(i).astype(np.float32)
    img_j = seq.image(j).astype(np.float32)
    _, depth_j = renderer.render(seq.poses[j])
    _, depth_i = renderer.render(seq.poses[i])
    H, W = depth_j.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    ok = np.isfinite(depth_j)
    X_j = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) * np.where(ok, depth_j, 0)[..., None]
    T_ij = np.linalg.inv(T_i) @ T_j  # camera-j coordinates -> camera-i coordinates
    X_i = X_j @ T_ij[:3, :3].T + T_ij[:3, 3]
    z = X_i[..., 2]
    ok &= z > 0.5
    ui = K[0, 0] * X_i[..., 0] / np.where(ok, z, 1) + K[0, 2]
    vi = K[1, 1] * X_i[..., 1] / np.where(ok, z, 1) + K[1, 2]
    ok &= (ui > 1) & (ui < W - 2) & (vi > 1) & (vi < H - 2)
    mx, my = ui.astype(np.float32), vi.astype(np.float32)
    warped = cv2.remap(img_i, mx, my, cv2.INTER_LINEAR)
    d_i = cv2.remap(depth_i.astype(np.float32), mx, my, cv2.INTER_NEAREST)
    ok &= np.isfinite(d_i) & (np.abs(d_i - z) < 0.02 * z)  # unoccluded in frame i
    err = np.abs(warped - img_j).mean(-1)[ok]
    return float(np.median(err)), int(ok.sum())


@pytest.mark.parametrize("gap", [1, 3])
def test_true_pose_warps_photometrically(rendered, gap):
    seq, renderer, poses = rendered
    # The poses and intrinsics come from the files the writer produced (poses/09.txt, calib.txt).
    np.testing.assert_allclose(seq.poses, poses, atol=1e-9)
    i, j = 2, 2 + gap
    err, n = _warp_error(seq, renderer, i, j, seq.poses[i], seq.poses[j])
    assert n > 0.3 * seq.image_size[0] * seq.image_size[1]
    assert err < 3.0, f"median photometric error {err:.2f} grey levels under the true pose"


def test_wrong_conventions_fail_the_warp(rendered):
    seq, renderer, _ = rendered
    i, j = 2, 5
    good, _ = _warp_error(seq, renderer, i, j, seq.poses[i], seq.poses[j])
    # Inverted relative motion (world-to-camera read as camera-to-world).
    T_rel = np.linalg.inv(seq.poses[i]) @ seq.poses[j]
    bad_inv, _ = _warp_error(seq, renderer, i, j, seq.poses[i], seq.poses[i] @ np.linalg.inv(T_rel))
    # A 1 degree yaw error.
    R = cv2.Rodrigues(np.array([0.0, np.deg2rad(1.0), 0.0]))[0]
    T_bad = seq.poses[j].copy()
    T_bad[:3, :3] = T_bad[:3, :3] @ R
    bad_rot, _ = _warp_error(seq, renderer, i, j, seq.poses[i], T_bad)
    assert bad_inv > 3 * good and bad_rot > 3 * good, (good, bad_inv, bad_rot)


def test_motion_statistics_are_kitti_like(default_params):
    m = MotionParams.from_params(default_params["domains"]["synth-kitti"]["render"]["motion"])
    poses = generate_trajectory(4000, m, np.random.default_rng(3))
    rel = np.linalg.inv(poses[1:]) @ poses[:-1]
    ang = np.degrees(np.arccos(np.clip((np.trace(rel[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)))
    step = np.linalg.norm(rel[:, :3, 3], axis=1)
    direction = np.abs(rel[:, :3, 3] / step[:, None]).mean(0)
    # KITTI seq 00: translation mean 0.82 m (p95 1.25); rotation mean 0.76, median 0.34, p95 3.3, max 4.8 deg.
    assert 0.65 < step.mean() < 1.0 and np.percentile(step, 95) < 1.4
    assert 0.15 < np.median(ang) < 0.6 and 0.5 < ang.mean() < 1.1
    assert 2.0 < np.percentile(ang, 95) < 4.5 and ang.max() < 6.0
    assert direction[2] > 0.99 and direction[0] < 0.05 and direction[1] < 0.05
    # The camera stays at its height: the road is the plane y = camera_height in every frame.
    assert np.abs(poses[:, 1, 3]).max() < 0.1


def test_antialiasing_does_not_shift_the_image(ci_params):
    dom = ci_params["domains"]["synth-kitti"]
    renderer, poses, _ = make_renderer(dom, "09")
    r = dom["render"]
    images = {}
    for s in (1, 3):
        rr = Renderer(renderer.scene, Camera.from_params(r), Appearance.from_params(r["appearance"]), s, r["max_depth"])
        images[s] = cv2.cvtColor(rr.render(poses[5])[0], cv2.COLOR_RGB2GRAY).astype(np.float64)
    (dx, dy), _ = cv2.phaseCorrelate(images[1], images[3])
    assert abs(dx) < 0.1 and abs(dy) < 0.1
    # Same picture (the difference is texture detail and edge aliasing), not a shifted one.
    assert np.abs(images[1] - images[3]).mean() < 8.0


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_bytes(ci_params, tmp_path, monkeypatch):
    p = _short(ci_params, tmp_path, frames=4, supersample=2, noise=1.5)
    digests = []
    for run in ("a", "b"):
        monkeypatch.chdir(tmp_path)
        (tmp_path / run).mkdir()
        monkeypatch.chdir(tmp_path / run)
        render_sequence(p, "synth-kitti", "09", progress=False)
        digests.append(_digest(tmp_path / run / "data/t/scenes/synth-kitti"))
    assert digests[0] == digests[1] and len(digests[0]) == 4 + 3
    p["domains"]["synth-kitti"]["render"]["seed"] += 1
    (tmp_path / "c").mkdir()
    monkeypatch.chdir(tmp_path / "c")
    render_sequence(p, "synth-kitti", "09", progress=False)
    other = _digest(tmp_path / "c" / "data/t/scenes/synth-kitti")
    assert other["sequences/09/image_2/000000.png"] != digests[0]["sequences/09/image_2/000000.png"]


def test_domains_differ_visibly(ci_params):
    """synth-apollo: other image size and intrinsics, brighter exposure, another camera height."""
    k, a = ci_params["domains"]["synth-kitti"]["render"], ci_params["domains"]["synth-apollo"]["render"]
    assert k["image_size"] != a["image_size"] and k["intrinsics"] != a["intrinsics"] and k["camera_height"] != a["camera_height"]
    imgs = {}
    for name in ("synth-kitti", "synth-apollo"):
        renderer, poses, _ = make_renderer(ci_params["domains"][name], "09" if name == "synth-kitti" else "00")
        imgs[name] = renderer.render(poses[3])[0]
    assert imgs["synth-kitti"].shape[:2] == tuple(k["image_size"])
    assert imgs["synth-apollo"].shape[:2] == tuple(a["image_size"])
    assert imgs["synth-apollo"].mean() > imgs["synth-kitti"].mean() + 10


def test_a_kitti_poses_file_can_drive_the_camera(ci_params, tmp_path):
    """domains.<d>.trajectory_files: the camera follows the file's poses, rebased to start at the identity."""
    from deepfepe.sequences.kitti_poses import write_kitti_poses
    from deepfepe.scenes.synth import sequence_poses

    m = MotionParams.from_params(ci_params["domains"]["synth-kitti"]["render"]["motion"])
    drive = generate_trajectory(90, m, np.random.default_rng(5))
    offset = np.eye(4)
    offset[:3, 3] = [3.0, 0.0, -7.0]  # a file whose first pose is not the identity
    write_kitti_poses(tmp_path / "09.txt", offset @ drive)
    dom = ci_params["domains"]["synth-kitti"]
    dom["trajectory_files"] = {"09": str(tmp_path / "09.txt")}
    poses = sequence_poses(dom, "09", np.random.default_rng(0))
    n = dom["render"]["frames"]["test"]
    np.testing.assert_allclose(poses, drive[:n], atol=1e-9)
    dom["render"]["frames"]["test"] = 200
    with pytest.raises(ValueError, match="fewer than the 200 frames"):
        sequence_poses(dom, "09", np.random.default_rng(0))


def test_quad_boxes_at_once_match_the_one_by_one_boxes(ci_params):
    """The batched bounding boxes of the ray caster equal the per-polygon ones (with near-plane
    clipping), for quads in front of the camera, behind it, straddling it and off the image."""
    renderer, _, _ = make_renderer(ci_params["domains"]["synth-kitti"], "09")
    rng = np.random.default_rng(3)
    o = rng.uniform([-30, -10, -5], [30, 10, 60], (400, 3))
    U, V = rng.normal(0, 4, (400, 3)), rng.normal(0, 4, (400, 3))
    corners = np.stack([o, o + U, o + U + V, o + V], axis=1)
    corners[:5, :, 2] = -1.0  # wholly behind the near plane
    batched = renderer._bboxes(corners)
    single = [renderer._bbox(c) for c in corners]
    assert batched == single
    kinds = {"none": sum(b is None for b in single), "straddling": int(((corners[..., 2] < 0.05).any(1) & (corners[..., 2] >= 0.05).any(1)).sum())}
    assert kinds["none"] >= 5 and kinds["straddling"] >= 20 and len(single) - kinds["none"] >= 100


def _reference_cast(r: Renderer, pose: np.ndarray):
    """The ray caster in its plain form (boolean indexing, per-pixel normals, a sum over the
    axis of 3): what Renderer.cast computes with faster gathers."""
    from deepfepe.scenes.render import NEAR

    f32, sc = np.float32, r.scene
    H, W = r.hi.height, r.hi.width
    R_wc, c = pose[:3, :3], pose[:3, 3]
    R_cw = R_wc.T
    depth, sid = np.full((H, W), np.inf, f32), np.full((H, W), -2, np.int64)
    tu, tv = np.zeros((H, W), f32), np.zeros((H, W), f32)
    dy = r.rays @ R_wc[1].astype(f32)
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = f32(sc.ground_y - c[1]) / dy
    hit = (dy > 1e-9) & (tg > NEAR) & (tg < r.max_depth)
    depth[hit], sid[hit] = tg[hit], -1
    pw = c + tg[hit][:, None].astype(np.float64) * (r.rays[hit] @ R_wc.T.astype(f32))
    tu[hit], tv[hit] = pw[:, 0], pw[:, 2]
    qs = r._visible_quads(R_cw, c)
    O, Us, Vs, Ns = (sc.origin[qs] - c) @ R_wc, sc.U[qs] @ R_wc, sc.V[qs] @ R_wc, r.uxv[qs] @ R_wc
    on, ou, ov = (O * Ns).sum(1), (O * Us).sum(1) / r.u2[qs], (O * Vs).sum(1) / r.v2[qs]
    for k, q in enumerate(qs):
        box = r._bbox(np.stack([O[k], O[k] + Us[k], O[k] + Us[k] + Vs[k], O[k] + Vs[k]]))
        if box is None:
            continue
        r0, r1, c0, c1 = box
        dots = r.rays[r0:r1, c0:c1] @ np.stack([Ns[k], Us[k] / r.u2[q], Vs[k] / r.v2[q]], axis=1).astype(f32)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = f32(on[k]) / dots[..., 0]
            a = t * dots[..., 1] - f32(ou[k])
            b = t * dots[..., 2] - f32(ov[k])
        m = (t > NEAR) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1) & (t < depth[r0:r1, c0:c1]) & (t < r.max_depth)
        depth[r0:r1, c0:c1][m], sid[r0:r1, c0:c1][m] = t[m], q
        tu[r0:r1, c0:c1][m] = (a * f32(np.sqrt(r.u2[q])) + f32(sc.u_offset[q]))[m]
        tv[r0:r1, c0:c1][m] = (-b * f32(np.sqrt(r.v2[q])))[m]
    normals_c = np.zeros((H, W, 3), f32)
    normals_c[sid == -1] = R_cw[:, 1]
    normals_c[sid >= 0] = sc.normal[sid[sid >= 0]] @ R_cw.T
    cosang = np.abs((r.rays * normals_c).sum(-1)) / r.ray_norm
    return depth, sid, tu, tv, depth * r.ray_norm / f32(r.hi.fx) / np.maximum(cosang, f32(0.25))


def _reference_shade(r: Renderer, depth, sid, tu, tv, footprint, pose) -> np.ndarray:
    """Renderer._shade in its plain form: fancy indexing and one texture lookup per (texture, mip)."""
    from deepfepe.scenes import textures

    f32 = np.float32
    img = np.zeros(sid.shape + (3,), f32)
    sky = sid == -2
    dw = r.rays[sky] @ pose[:3, :3].T
    t = np.clip(-dw[:, 1] / np.linalg.norm(dw, axis=1), 0, 1)[:, None]
    img[sky] = (1 - t) * np.array([0.86, 0.88, 0.92]) + t * np.array([0.45, 0.62, 0.9])
    surf = ~sky
    s = sid[surf] + 1
    tile = r.surf_tile[s]
    level = np.floor(np.log2(np.maximum(footprint[surf] * (f32(textures.TILE) / tile[:, 0]), f32(1.0))))
    level = np.clip(np.nan_to_num(level, nan=0.0, posinf=0.0), 0, textures.MIP_LEVELS - 1).astype(np.int64)
    keys = r.surf_texture[s] * textures.MIP_LEVELS + level
    u, v = tu[surf] / tile[:, 0], tv[surf] / tile[:, 1]
    cols = np.zeros((len(s), 3), f32)
    for key in np.unique(keys):
        sel = keys == key
        tex = textures.texture_pyramid(r.scene.texture_names[key // textures.MIP_LEVELS])[key % textures.MIP_LEVELS]
        mx = (np.mod(u[sel], 1.0) * tex.shape[0] - 0.5).astype(f32)[None]
        my = (np.mod(v[sel], 1.0) * tex.shape[0] - 0.5).astype(f32)[None]
        if mx.shape[1] > 30000:  # cv2.remap's map limit; the renderer lays samples out in rows
            pytest.skip("reference lookups are one row")
        cols[sel] = cv2.remap(tex, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).reshape(-1, 3)
    img[surf] = cols * (r.surf_tint[s] * r.surf_shade[s, None])
    return img


def test_the_fast_gathers_render_what_the_plain_form_renders(ci_params):
    """Renderer.cast and Renderer._shade (np.take / np.compress gathers, whole-row views, the
    constants computed per quad at once, t - floor(t) for the wrap) give, to the bit, what the plain
    boolean-indexing form gives on frames with ground, facades, cars and sky, at a small size so
    each texture lookup of the reference fits one row."""
    dom = ci_params["domains"]["synth-kitti"]
    dom["render"]["image_size"] = [48, 160]
    dom["render"]["intrinsics"] = [92.6, 92.6, 79.5, 23.5]
    renderer, poses, _ = make_renderer(dom, "09")
    seen = set()
    for pose in poses[:: max(1, len(poses) // 6)]:
        got = renderer.cast(pose)
        want = _reference_cast(renderer, pose)
        for g, w, name in zip(got, want, ("depth", "sid", "tu", "tv", "footprint")):
            assert g.dtype == w.dtype and g.tobytes() == w.tobytes(), name
        seen |= set(np.unique(np.sign(got[1])).tolist())
        img = renderer._shade(*got, pose)
        assert img.tobytes() == _reference_shade(renderer, *want, pose).tobytes()
    assert seen == {-1, 1}  # sky or ground (negative ids) and quads were both drawn


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_texel_coordinates_wrap_like_numpy_mod(dtype):
    """textures._texel_coords equals (np.mod(t, 1) * size - 0.5) as float32, zero-padded, to the
    bit: negative, integral, signed-zero, tiny and large coordinates."""
    from deepfepe.scenes.textures import _texel_coords

    rng = np.random.default_rng(5)
    t = np.concatenate([rng.normal(0, s, 4000) for s in (1e-6, 1e-2, 1.0, 1e2, 1e5)]
                       + [np.arange(-5, 6), [-0.0, 0.0, -1e-30, 1e-30, -0.5, 0.5, -1.0 + 1e-7]]).astype(dtype)
    want = np.zeros(len(t) + 7, np.float32)
    want[: len(t)] = np.mod(t, 1.0) * 64 - 0.5
    got = _texel_coords(t, 64, len(t) + 7)
    assert got.dtype == np.float32 and got.tobytes() == want.tobytes()
    assert (got[: len(t)] >= -0.5).all() and (got[: len(t)] <= 63.5).all()
