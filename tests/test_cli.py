"""The `deepfepe` console command: help texts, one-line errors with exit status 2, `estimate` on
rendered image pairs with a known relative pose, and `kitti-metric` on pose files."""
from __future__ import annotations

import argparse
import copy
import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfepe.cli import build_parser
from deepfepe.config import load_params
from deepfepe.sequences.kitti_poses import write_kitti_poses
from deepfepe.scenes.synth import make_renderer
from tests.conftest import run_cli

REPO = Path(__file__).resolve().parents[1]
PARAMS = str(REPO / "params.yaml")
CI = str(REPO / "workflow" / "params" / "ci.yaml")
SCRIPT = Path(sys.executable).with_name("deepfepe")
STAGES = {"render", "cache", "evaluate", "vo", "correspondences", "tables", "figures", "mlflow-init", "runs",
          "shapes", "magicpoint", "ha-labels", "superpoint", "keypoint-figure", "pe-train", "e2e-train", "diagnose", "summary",
          "paper-figures", "keypoint-distribution", "benchmarks-report",
          "dvc-yaml", "estimate", "trajectory", "convert-apolloscape", "kitti-metric"}


pytestmark = pytest.mark.usefixtures("keep_thread_settings")


def _python(code: str, **env: str) -> str:
    """stdout of ``python -c code`` in a fresh interpreter, without inherited thread settings."""
    import os

    e = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    r = subprocess.run([sys.executable, "-c", code], env={**e, **env}, capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout.strip()


def test_thread_budget_reaches_torch_in_every_command():
    net = _python("from deepfepe.cli import _threads; _threads(3, 'cache'); import torch, cv2; print(torch.get_num_threads(), cv2.getNumThreads())")
    light = _python("import torch; from deepfepe.cli import _threads; _threads(3, 'tables'); print(torch.get_num_threads())")
    assert net == "3 3" and light == "3"


def test_stages_without_networks_do_not_import_torch():
    """Importing torch costs ~2 s per job; the stage commands that never use it do not pay it."""
    code = ("import sys; from deepfepe import cli; cli._threads(1, 'tables'); import deepfepe.report.tables, deepfepe.report.claims, "
            "deepfepe.scenes.synth, deepfepe.tracking, deepfepe.report.benchmarks, deepfepe.config, deepfepe.errors, "
            "deepfepe.io, deepfepe.dvc_yaml; print('torch' in sys.modules)")
    assert _python(code) == "False"


run = run_cli


# --- help ---------------------------------------------------------------------------------
def _subcommands() -> dict[str, argparse.ArgumentParser]:
    ap = build_parser()
    (sub,) = [a for a in ap._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def test_every_stage_is_a_subcommand():
    assert set(_subcommands()) == STAGES


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_help_of_every_subcommand(stage, capsys):
    code, out, _ = run([stage, "--help"], capsys)
    assert code == 0
    assert "Reads:" in out
    assert "Writes:" in out or "Prints:" in out
    assert out.startswith(f"usage: deepfepe {stage}")


def test_top_level_help_lists_stages(capsys):
    code, out, _ = run(["--help"], capsys)
    assert code == 0
    for s in STAGES:
        assert s in out


def test_top_level_help_groups_stages_apart_from_user_tools(capsys):
    from deepfepe.cli import user_tools

    USER_TOOLS = user_tools()
    code, out, _ = run(["--help"], capsys)
    assert code == 0
    stages_at, tools_at = out.index("pipeline stages"), out.index("user tools:")
    assert stages_at < tools_at
    listed = {line.split()[0]: i for i, line in enumerate(out.splitlines()) if line.startswith("  ") and line.split()}
    body = out.splitlines()
    tools_line = next(i for i, line in enumerate(body) if line.startswith("user tools:"))
    assert set(USER_TOOLS) == {"estimate", "trajectory", "convert-apolloscape", "kitti-metric", "runs", "dvc-yaml"}
    for name in STAGES:
        assert name in listed, name
        assert (listed[name] > tools_line) == (name in USER_TOOLS), name
    assert sum(line.split()[0] == "estimate" for line in body if line.startswith("  ") and line.split()) == 1, "listed twice"


def test_version_is_the_installed_package_version(capsys):
    from importlib.metadata import version

    code, out, _ = run(["--version"], capsys)
    assert code == 0 and out.strip() == f"deepfepe {version('deepfepe')}"
    r = subprocess.run([str(SCRIPT), "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == out.strip()


def test_no_subcommand_is_a_usage_error(capsys):
    code, _, err = run([], capsys)
    assert code == 2 and "usage:" in err


def test_console_script_help():
    assert SCRIPT.is_file(), SCRIPT
    r = subprocess.run([str(SCRIPT), "estimate", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "Reads:" in r.stdout and "Prints:" in r.stdout and "--intrinsics" in r.stdout


# --- estimate: errors ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def images(tmp_path_factory) -> dict:
    """Rendered pairs with a known relative pose: colour 128x416 PNG, its grey version, colour 200x300 JPEG.

    Camera 2 is camera 1 moved 0.9 m forward and rotated 3 degrees (mostly yaw), so an estimate
    near the identity would be off by 3 degrees.
    """
    d = tmp_path_factory.mktemp("images")
    p = load_params([PARAMS, CI])
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.deg2rad(3.0) * np.array([0.2, 1.0, 0.1]) / np.linalg.norm([0.2, 1.0, 0.1]))[0]
    T[:3, 3] = [0.1, 0.02, 0.9]
    out = {}
    for name, size, intr in (("kitti", None, None), ("small", [200, 300], [180.0, 180.0, 149.5, 99.5])):
        dom = copy.deepcopy(p["domains"]["synth-kitti"])
        if size:
            dom["render"]["image_size"], dom["render"]["intrinsics"] = size, intr
        renderer, poses, _ = make_renderer(dom, "09")
        P1 = poses[5]
        P2 = P1 @ T
        img1, _ = renderer.render(P1)
        img2, _ = renderer.render(P2)
        rel = np.linalg.inv(P2) @ P1          # camera-1 -> camera-2: X2 = R X1 + t
        K = renderer.camera.K
        entry = {"R": rel[:3, :3], "t": rel[:3, 3], "K": f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", "shape": img1.shape}
        ext = ".png" if name == "kitti" else ".jpg"
        f1, f2 = d / f"{name}1{ext}", d / f"{name}2{ext}"
        opts = [] if ext == ".png" else [cv2.IMWRITE_JPEG_QUALITY, 95]
        assert cv2.imwrite(str(f1), img1[..., ::-1], opts) and cv2.imwrite(str(f2), img2[..., ::-1], opts)
        entry["files"] = (str(f1), str(f2))
        out[name] = entry
        if name == "kitti":
            g1, g2 = d / "grey1.png", d / "grey2.png"
            cv2.imwrite(str(g1), cv2.cvtColor(img1, cv2.COLOR_RGB2GRAY))
            cv2.imwrite(str(g2), cv2.cvtColor(img2, cv2.COLOR_RGB2GRAY))
            out["grey"] = dict(entry, files=(str(g1), str(g2)))
    return out


def _estimate(files, K, capsys, *extra) -> tuple[int, str, str]:
    return run(["estimate", *files, "--intrinsics=" + K, "--configfile", PARAMS, *extra], capsys)


def test_estimate_missing_image(images, tmp_path, capsys):
    missing = tmp_path / "no_such_image.png"
    code, out, err = _estimate([images["kitti"]["files"][0], str(missing)], images["kitti"]["K"], capsys)
    assert code == 2
    assert str(missing) in err and "missing image" in err
    assert err.startswith("deepfepe estimate: error:") and "Traceback" not in err
    assert out == ""


def test_estimate_not_an_image(images, tmp_path, capsys):
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(bytes(range(256)) * 7)
    code, _, err = _estimate([str(garbage), images["kitti"]["files"][1]], images["kitti"]["K"], capsys)
    assert code == 2
    assert "cannot decode" in err and str(garbage) in err


@pytest.mark.parametrize("text", ["1,2,3", "a,b,c,d", "-1,1,1,1", "1,0,1,1", "1,2,3,4,5", "nan,1,1,1", ""])
def test_estimate_malformed_intrinsics(images, text, capsys):
    code, out, err = _estimate(images["kitti"]["files"], text, capsys)
    assert code == 2
    assert "--intrinsics" in err and "fx,fy,cx,cy" in err
    assert out == ""


def test_estimate_negative_intrinsics_as_separate_argument(images, capsys):
    # `--intrinsics -1,1,1,1` looks like an option to argparse: still a usage error naming --intrinsics.
    code, _, err = run(["estimate", *images["kitti"]["files"], "--intrinsics", "-1,1,1,1", "--configfile", PARAMS], capsys)
    assert code == 2 and "--intrinsics" in err


def test_estimate_unknown_variant(images, capsys):
    code, _, err = _estimate(images["kitti"]["files"], images["kitti"]["K"], capsys, "--variant", "Si-Rann")
    assert code == 2
    assert "'Si-Rann'" in err and "Si-Ran, Si-MAGSAC" in err


def test_estimate_missing_configfile(images, tmp_path, capsys):
    code, _, err = run(["estimate", *images["kitti"]["files"], "--intrinsics=" + images["kitti"]["K"],
                        "--configfile", str(tmp_path / "nope.yaml")], capsys)
    assert code == 2 and "nope.yaml" in err


def test_estimate_textureless_images_fail_with_status_3(tmp_path, capsys):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    cv2.imwrite(str(a), np.full((64, 96), 128, np.uint8))
    cv2.imwrite(str(b), np.full((64, 96), 128, np.uint8))
    code, out, err = _estimate([str(a), str(b)], "100,100,47.5,31.5", capsys, "--variant", "Si-MAGSAC")
    assert code == 3
    o = json.loads(out)
    assert o["ok"] is False and o["R"] is None and o["matches"] == 0
    assert "estimation failed" in err


# --- estimate: success --------------------------------------------------------------------
def _rotation_error_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R1.T @ R2) - 1) / 2, -1, 1))))


@pytest.mark.parametrize("case, variant", [("kitti", "Si-MAGSAC"), ("kitti", "Si-Ran"), ("grey", "Si-MAGSAC"), ("small", "Si-MAGSAC"), ("small", "Si-Ran")])
def test_estimate_recovers_known_pose(images, case, variant, capsys):
    im = images[case]
    if case == "grey":
        assert cv2.imread(im["files"][0], cv2.IMREAD_UNCHANGED).ndim == 2
    if case == "small":
        assert cv2.imread(im["files"][0]).shape == (200, 300, 3)
    code, out, err = _estimate(im["files"], im["K"], capsys, "--variant", variant)
    assert code == 0, err
    o = json.loads(out)
    assert {"R", "t", "rotation_angle_deg", "matches", "inliers", "keypoints", "ok", "variant"} <= set(o)
    assert o["ok"] is True and o["variant"] == variant
    R, t = np.array(o["R"]), np.array(o["t"])
    assert R.shape == (3, 3) and t.shape == (3,)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
    assert np.linalg.norm(t) == pytest.approx(1.0, abs=1e-9)
    true_angle = _rotation_error_deg(np.eye(3), im["R"])
    assert true_angle == pytest.approx(3.0, abs=0.2)
    assert _rotation_error_deg(R, im["R"]) < 0.5
    assert o["rotation_angle_deg"] == pytest.approx(_rotation_error_deg(np.eye(3), R), abs=1e-6)
    assert abs(o["rotation_angle_deg"] - true_angle) < 0.5
    # Translation direction (sign included: the convention is X2 = R X1 + t).
    t_true = im["t"] / np.linalg.norm(im["t"])
    assert np.degrees(np.arccos(np.clip(t @ t_true, -1, 1))) < 10.0
    assert o["matches"] >= o["inliers"] >= 50
    assert all(k >= o["matches"] for k in o["keypoints"])


def test_estimate_runs_from_any_folder(images, tmp_path):
    """The console script from a folder without params.yaml, with relative image paths: it takes
    the project's parameters and finds the images where the user is."""
    im = images["kitti"]
    here = tmp_path / "elsewhere"
    here.mkdir()
    for f in im["files"]:
        shutil.copy(f, here / Path(f).name)
    names = [Path(f).name for f in im["files"]]
    r = subprocess.run([str(SCRIPT), "estimate", *names, "--intrinsics", im["K"], "--variant", "Si-MAGSAC",
                        "--plot", "pair.png"], cwd=here, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    o = json.loads(r.stdout)
    assert _rotation_error_deg(np.array(o["R"]), im["R"]) < 0.5
    assert (here / "pair.png").is_file(), "--plot is relative to where the user runs it"
    assert not (REPO / "pair.png").exists()


def test_estimate_restores_the_current_folder(images, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = _estimate(images["kitti"]["files"], images["kitti"]["K"], capsys, "--variant", "Si-Ran")
    assert code == 0, err
    assert Path.cwd() == tmp_path


# --- estimate: learned variants -------------------------------------------------------------
@pytest.fixture(scope="module")
def random_checkpoints(tmp_path_factory) -> tuple[str, str]:
    """Untrained SuperPoint and DeepF at the default profile's widths, as the pipeline writes them."""
    from deepfepe.features.superpoint import SuperPoint
    from deepfepe.checkpoint_files import TrainState, save_checkpoint
    from deepfepe.pose.deepf import make_model

    d = tmp_path_factory.mktemp("ckpt")
    p = load_params([PARAMS])
    import torch

    torch.manual_seed(0)
    save_checkpoint(d / "sp.pt", SuperPoint(width=p["fe"]["width"]), None, TrainState(), "x")
    save_checkpoint(d / "df.pt", make_model(p["pe"]), None, TrainState(), "x")
    return str(d / "sp.pt"), str(d / "df.pt")


@pytest.mark.parametrize("src", [(200, 300), (400, 600), (100, 1000)])
def test_resized_image_content_lands_where_the_scaled_intrinsics_project(src):
    """A blob drawn at the projection of a ray, after resize_image to 128x416, has its centroid
    at the ray's projection under scale_intrinsics (up- and down-scaling, anti-aliased)."""
    from deepfepe.sequences.resize import resize_image, scale_intrinsics

    h, w = src
    K = np.array([[0.6 * w, 0, (w - 1) / 2], [0, 0.6 * w, (h - 1) / 2], [0, 0, 1]])
    X = np.array([0.11, -0.01, 1.0])
    x = K @ X
    x = x[:2] / x[2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    r = 0.05 * min(h, w)
    img = np.exp(-((xx - x[0]) ** 2 + (yy - x[1]) ** 2) / (2 * r ** 2)).astype(np.float32)
    small = resize_image(img, (128, 416)).astype(np.float64)
    yy, xx = np.mgrid[0:128, 0:416].astype(np.float64)
    centroid = np.array([(small * xx).sum(), (small * yy).sum()]) / small.sum()
    K2 = scale_intrinsics(K, src, (128, 416))
    x2 = K2 @ X
    np.testing.assert_allclose(centroid, x2[:2] / x2[2], atol=0.02)
    np.testing.assert_allclose(np.diag(K2)[:2], [K[0, 0] * 416 / w, K[1, 1] * 128 / h])


def test_working_size_keeps_the_aspect_ratio_and_the_pixel_count():
    from deepfepe.estimate import working_size

    for src in ((500, 741), (200, 300), (128, 416), (1000, 100)):
        h, w = working_size(src, (128, 416))
        assert abs(h * w / (128 * 416) - 1) < 0.02, (src, h, w)
        assert abs((w / h) / (src[1] / src[0]) - 1) < 0.02, (src, h, w)
    assert working_size((128, 416), (128, 416)) == (128, 416)


@pytest.mark.parametrize("case", ["small", "grey"])
def test_estimate_learned_variant_at_model_resolution(images, random_checkpoints, case, tmp_path, capsys):
    """Any size, colour or grey: resized to the training frames' pixel count with its own aspect ratio
    (200x300 -> 188x283 for 128x416 training frames), intrinsics scaled, DeepF weights summarised, plot drawn.

    The outcome is success (status 0, a pose), not a failure (status 3): the untrained SuperPoint
    still finds over 400 matches on these textured renders (8 are needed), and recoverPose on the
    essential matrix of any finite F that DeepF predicts puts some of them in front of both
    cameras. The pose itself is not checked (the networks are random), only that it is one.
    """
    from deepfepe.estimate import working_size
    from deepfepe.sequences.resize import scale_intrinsics

    im = images[case]
    sp, df = random_checkpoints
    plot = tmp_path / "pair.png"
    code, out, err = _estimate(im["files"], im["K"], capsys, "--variant", "Sp-Df-fp-end", "--superpoint", sp,
                               "--checkpoint", df, "--plot", str(plot))
    assert code == 0, err
    o = json.loads(out)
    assert o["ok"] is True and o["variant"] == "Sp-Df-fp-end"
    h, w = im["shape"][:2]
    used = list(working_size((h, w), (128, 416)))
    assert o["resolution"]["input"] == [h, w] and o["resolution"]["used"] == used and o["resolution"]["trained"] == [128, 416]
    if case == "small":
        assert used == [188, 283]
    fx, fy, cx, cy = map(float, im["K"].split(","))
    K2 = scale_intrinsics(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), (h, w), tuple(used))
    np.testing.assert_allclose(o["intrinsics_used"], [K2[0, 0], K2[1, 1], K2[0, 2], K2[1, 2]])
    assert K2[0, 0] / K2[1, 1] == pytest.approx(fx / fy, rel=0.02), "no anisotropic squeeze"
    assert o["checkpoints"] == {"superpoint": sp, "deepf": df}
    assert 100 <= o["correspondences"] <= o["matches"] <= min(o["keypoints"])  # far from the 8 needed
    assert 1 <= o["inliers"] <= o["correspondences"]  # the matches recoverPose puts in front of both cameras
    wts = o["deepf_weights"]
    assert 1.0 / o["correspondences"] <= wts["max"] <= 1.0 and 1.0 <= wts["effective_points"] <= o["correspondences"]
    assert 0.1 <= wts["top10_mass"] <= 1.0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    R, t = np.array(o["R"]), np.array(o["t"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
    assert t.shape == (3,) and np.linalg.norm(t) == pytest.approx(1.0, abs=1e-9)
    assert o["rotation_angle_deg"] == pytest.approx(_rotation_error_deg(np.eye(3), R), abs=1e-6)
    np.testing.assert_allclose(np.deg2rad(o["rotation_vector_deg"]), cv2.Rodrigues(R)[0].ravel(), atol=1e-9)


def test_estimate_without_the_pipeline_checkpoints_says_what_to_do(images, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no data/default here
    code, out, err = _estimate(images["kitti"]["files"], images["kitti"]["K"], capsys)  # default variant Sp-Df-fp-end
    assert code == 2 and out == ""
    assert "data/default/e2e/Sp-Df-fp-end/seed0/superpoint.pt" in err and "--superpoint" in err


def test_estimate_images_of_different_sizes(images, capsys):
    code, _, err = _estimate([images["kitti"]["files"][0], images["small"]["files"][1]], images["kitti"]["K"], capsys, "--variant", "Si-MAGSAC")
    assert code == 2 and "differ in size" in err and "416x128" in err and "300x200" in err


# --- kitti-metric -------------------------------------------------------------------------
def _straight(n: int = 60, step: float = 1.0) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = step * np.arange(n)
    return poses


@pytest.fixture
def pose_files(tmp_path) -> tuple[str, str]:
    gt, est = tmp_path / "gt.txt", tmp_path / "est.txt"
    write_kitti_poses(gt, _straight())
    write_kitti_poses(est, _straight(step=2.0))
    return str(gt), str(est)


def test_kitti_metric_aligned_scale_is_free(pose_files, capsys):
    code, out, err = run(["kitti-metric", *pose_files, "--lengths", "10,20", "--step", "5"], capsys)
    assert code == 0, err
    m = json.loads(out)
    assert m["t_err_percent"] == pytest.approx(0.0, abs=1e-6)
    assert m["r_err_deg_per_100m"] == pytest.approx(0.0, abs=1e-6)
    assert m["align_scale"] == pytest.approx(0.5, rel=1e-9)
    assert set(m["per_length"]) == {"10", "20"}
    # Starts every 5 frames of 60 (1 m apart): segments of 10 m from frames 0..45, of 20 m from 0..35.
    assert m["per_length"]["10"]["num_segments"] == 10 and m["per_length"]["20"]["num_segments"] == 8
    assert m["num_segments"] == 18


def test_kitti_metric_without_alignment_sees_the_scale(pose_files, capsys):
    code, out, err = run(["kitti-metric", *pose_files, "--lengths", "10,20", "--step", "5", "--no-align"], capsys)
    assert code == 0, err
    m = json.loads(out)
    # Devkit segments end at the first frame *beyond* L metres: 11 m for L = 10, 21 m for L = 20
    # (1 m steps). The estimate covers twice that, and the error is divided by L.
    assert m["per_length"]["10"]["t_err_percent"] == pytest.approx(110.0, rel=1e-9)
    assert m["per_length"]["20"]["t_err_percent"] == pytest.approx(105.0, rel=1e-9)
    assert m["t_err_percent"] == pytest.approx((10 * 110.0 + 8 * 105.0) / 18, rel=1e-9)
    assert m["r_err_deg_per_100m"] == pytest.approx(0.0, abs=1e-9)
    assert m["align_scale"] is None


def test_kitti_metric_identical_files_without_alignment(pose_files, capsys):
    gt, _ = pose_files
    code, out, _ = run(["kitti-metric", gt, gt, "--lengths", "10", "--no-align"], capsys)
    assert code == 0
    assert json.loads(out)["t_err_percent"] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("text", ["100,abc", "100,,200", "-10", "0", "nan"])
def test_kitti_metric_bad_lengths_are_a_one_line_error(pose_files, text, capsys):
    code, out, err = run(["kitti-metric", *pose_files, "--lengths", text], capsys)
    assert code == 2 and out == ""
    assert err.startswith("deepfepe kitti-metric: error: --lengths") and repr(text) in err and "Traceback" not in err


def test_kitti_metric_mismatched_lengths(tmp_path, pose_files, capsys):
    gt, _ = pose_files
    short = tmp_path / "short.txt"
    write_kitti_poses(short, _straight(59))
    code, out, err = run(["kitti-metric", gt, str(short), "--lengths", "10"], capsys)
    assert code == 2
    assert gt in err and str(short) in err and "60" in err and "59" in err
    assert out == ""


def test_kitti_metric_no_segment_fits(pose_files, capsys):
    code, _, err = run(["kitti-metric", *pose_files], capsys)   # default lengths 100..800 m > 59 m path
    assert code == 2 and "no KITTI segment fits" in err


def test_kitti_metric_malformed_file(tmp_path, pose_files, capsys):
    gt, _ = pose_files
    bad = tmp_path / "bad.txt"
    bad.write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    code, _, err = run(["kitti-metric", gt, str(bad), "--lengths", "10"], capsys)
    assert code == 2 and str(bad) in err and "line 1" in err


def test_kitti_metric_console_script(pose_files):
    r = subprocess.run([str(SCRIPT), "kitti-metric", *pose_files, "--lengths", "10,20", "--step", "5", "--no-align"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["t_err_percent"] == pytest.approx((10 * 110.0 + 8 * 105.0) / 18, rel=1e-9)


# --- render -------------------------------------------------------------------------------
def test_render_unknown_domain(capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)          # nothing may be written anywhere
    code, _, err = run(["render", "--domain", "synth-moon", "--sequence", "09", "--configfile", PARAMS], capsys)
    assert code == 2
    assert "unknown domain 'synth-moon'" in err and "synth-kitti" in err
    assert list(tmp_path.iterdir()) == []


def test_render_unknown_sequence(capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(["render", "--domain", "synth-kitti", "--sequence", "99", "--configfile", PARAMS], capsys)
    assert code == 2 and "'99'" in err and "09" in err
    assert list(tmp_path.iterdir()) == []


def test_stage_default_configfile_is_relative_to_cwd(capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)          # no params.yaml here
    code, _, err = run(["render", "--domain", "synth-kitti", "--sequence", "09"], capsys)
    assert code == 2 and "params.yaml" in err and "not found" in err


def test_console_script_error_is_one_line(tmp_path):
    r = subprocess.run([str(SCRIPT), "render", "--domain", "synth-moon", "--sequence", "09", "--configfile", PARAMS],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "synth-moon" in r.stderr and "Traceback" not in r.stderr


# --- feature-extraction stages: bad files ---------------------------------------------------
@pytest.fixture
def tmp_store(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    return tmp_path


def test_magicpoint_names_a_missing_shapes_file(tmp_store, capsys):
    missing = tmp_store / "nope" / "train.h5"
    code, _, err = run(["magicpoint", "--configfile", str(PARAMS), "--train", str(missing), "--val", str(missing),
                        "--out-dir", str(tmp_store / "mp"), "--quiet"], capsys)
    assert code == 2 and str(missing) in err and "regenerate" in err.lower()


def test_ha_labels_names_an_unreadable_checkpoint(tmp_store, capsys):
    bad = tmp_store / "best.pt"
    bad.write_bytes(b"not a checkpoint")
    code, _, err = run(["ha-labels", "--configfile", str(PARAMS), "--domain", "synth-kitti", "--split", "train",
                        "--model", str(bad), "--out", str(tmp_store / "l.h5"), "--quiet"], capsys)
    assert code == 2 and str(bad) in err and "unreadable" in err


@pytest.mark.parametrize("args,needle", [
    (["--variant", "Si-Ran", "--train", "t.h5", "--val", "v.h5"], "only deepf variants are trained"),
    (["--variant", "Si-Df-fp", "--train", "t.h5", "--val", "v.h5"], "starts from the checkpoint of Si-Df-f"),
    (["--variant", "Si-Df-f", "--train", "missing/train.h5", "--val", "v.h5"], "missing/train.h5"),
    (["--variant", "Nope", "--train", "t.h5", "--val", "v.h5"], "unknown variant 'Nope'"),
    (["--variant", "Sp-Df-fp-end", "--train", "t.h5", "--val", "v.h5"], "e2e-train"),
])
def test_pe_train_bad_input_names_the_problem(args, needle, repo, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(["pe-train", "--configfile", str(repo / "params.yaml"), *args, "--out-dir", "out"], capsys)
    assert code == 2 and needle in err, err
    assert not (tmp_path / "out").exists()


def test_evaluate_of_a_deepf_variant_needs_its_model(repo, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(["evaluate", "--configfile", str(repo / "params.yaml"), "--variant", "Si-Df-f", "--domain", "synth-kitti",
                        "--cache", "c.h5", "--pairs", "p.csv", "--metrics", "m.json"], capsys)
    assert code == 2 and "--model" in err, err


@pytest.mark.parametrize("args,needle", [
    (["--variant", "Sp-Df-f", "--superpoint", "sp.pt", "--init", "df.pt"], "is not end-to-end"),
    (["--variant", "Sp-Df-fp-end", "--superpoint", "missing/sp.pt", "--init", "df.pt"], "missing/sp.pt"),
    (["--variant", "Sp-Df-fp-end", "--superpoint", "sp.pt", "--init", "missing/df.pt"], "missing/df.pt"),
    (["--variant", "Sp-Df-nope-end", "--superpoint", "sp.pt", "--init", "df.pt"], "unknown variant 'Sp-Df-nope-end'"),
    (["--variant", "Sp-Df-fp-end", "--superpoint", "sp.pt", "--init", "df.pt", "--val-cache", "missing/val.h5"], "missing/val.h5"),
    (["--variant", "Sp-Df-fp-end", "--superpoint", "sp.pt", "--init", "df.pt", "--val-cache", "test.h5"],
     "split 'test' (expected 'val')"),
])
def test_e2e_train_bad_input_names_the_problem(args, needle, repo, tmp_path, capsys, monkeypatch):
    from deepfepe.config import load_params
    from deepfepe.features.cache import CacheWriter
    from deepfepe.features.correspondences import feature_params

    monkeypatch.chdir(tmp_path)
    (tmp_path / "sp.pt").write_bytes(b"x")
    (tmp_path / "df.pt").write_bytes(b"x")
    # A SuperPoint cache of pe.domain with the current settings, but of the test split.
    fp = feature_params(load_params([repo / "params.yaml"]), "superpoint")
    with CacheWriter(tmp_path / "test.h5", 0, 4, {"features": "superpoint", "feature_params": fp, "domain": "synth-kitti",
                                                  "split": "test"}):
        pass
    code, _, err = run(["e2e-train", "--configfile", str(repo / "params.yaml"), *args, "--out-dir", "out"], capsys)
    assert code == 2 and needle in err, err
    assert not (tmp_path / "out").exists()


def test_e2e_train_without_a_gradient_path_stops(repo, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "frozen.yaml").write_text("e2e:\n  train_pe: false\n  softargmax: false\n")
    code, _, err = run(["e2e-train", "--configfile", str(repo / "params.yaml"), "frozen.yaml", "--variant", "Sp-Df-fp-end",
                        "--superpoint", "sp.pt", "--init", "df.pt", "--out-dir", "out"], capsys)
    assert code == 2 and "nothing to train" in err and "Softargmax" in err, err


def test_aspect_preserving_resize_gives_the_same_pose_at_two_image_sizes(random_checkpoints, monkeypatch):
    """One scene rendered at 200x300 and at 400x600 (same field of view): the learned path resizes
    both to the same working size with its scaled intrinsics, so the pose must agree between the
    sizes and with the truth. SIFT stands in for SuperPoint here (an untrained network has no
    reliable matches); the resizing, the intrinsics and the pose code are the learned variants'."""
    from deepfepe import estimate as est
    from deepfepe.features.sift import Sift

    p = load_params([PARAMS, CI])
    monkeypatch.setattr("deepfepe.features.correspondences.make_extractor", lambda params, f, m=None: Sift(params["features"]["sift"]))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.deg2rad(2.0) * np.array([0.1, 1.0, 0.05]) / np.linalg.norm([0.1, 1.0, 0.05]))[0]
    T[:3, 3] = [0.05, 0.01, 0.9]
    poses = []
    for size, f in (([200, 300], 180.0), ([400, 600], 360.0)):
        dom = copy.deepcopy(p["domains"]["synth-kitti"])
        dom["render"]["image_size"] = size
        dom["render"]["intrinsics"] = [f, f, (size[1] - 1) / 2, (size[0] - 1) / 2]
        renderer, cam_poses, _ = make_renderer(dom, "09")
        P1 = cam_poses[5]
        img1, _ = renderer.render(P1)
        img2, _ = renderer.render(P1 @ T)
        rel = np.linalg.inv(P1 @ T) @ P1
        r = est.estimate_pair(p, "Sp-Ran", img1, img2, renderer.camera.K, superpoint=random_checkpoints[0])
        assert r["ok"] and r["resolution"]["used"] == [188, 283], r["resolution"]
        R, t = np.array(r["R"]), np.array(r["t"])
        assert _rotation_error_deg(R, rel[:3, :3]) < 0.3
        assert np.degrees(np.arccos(np.clip(t @ rel[:3, 3] / np.linalg.norm(rel[:3, 3]), -1, 1))) < 5.0
        poses.append((R, t))
    assert _rotation_error_deg(poses[0][0], poses[1][0]) < 0.3
    assert np.degrees(np.arccos(np.clip(poses[0][1] @ poses[1][1], -1, 1))) < 5.0


# --- estimate: a registered model -------------------------------------------------------------
@pytest.fixture
def registered(random_checkpoints, tmp_path, monkeypatch):
    """A store in tmp_path holding one training run whose networks were logged and registered as
    the pipeline does (deepfepe.registry), aliased best."""
    from mlflow.tracking import MlflowClient

    from deepfepe import registry, tracking

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)  # the store's artifacts go to ./mlruns
    p = load_params([PARAMS])
    sp, df = random_checkpoints
    with tracking.stage_run(p, "e2e_train", "Sp-Df-fp-end", "synth-kitti", {}, extra_tags={"seed": "0"}) as run:
        version = registry.log_and_register(run.client, run.run_id, registry.POSE_MODEL,
                                            {"kind": "pose", "variant": "Sp-Df-fp-end", "seed": "0", "profile": "default"},
                                            p, {"superpoint": sp, "deepf": df}, [registry.pose_alias("default", "Sp-Df-fp-end", 0)])
        registry.log_and_register(run.client, run.run_id, registry.DETECTOR_MODELS["superpoint"],
                                  {"kind": "detector", "network": "superpoint", "profile": "default"}, p, {"detector": sp}, ["default"])
    assert registry.set_best(MlflowClient(uri), "default", "Sp-Df-fp-end", 0) == version == "1"
    return uri


def test_estimate_with_a_registered_model_equals_its_checkpoints(images, random_checkpoints, registered, capsys):
    sp, df = random_checkpoints
    im = images["kitti"]
    code, out, err = run(["estimate", *im["files"], "--intrinsics", im["K"], "--model", "models:/deepfepe@best"], capsys)
    assert code in (0, 3), err
    via_model = json.loads(out)
    code, out, err = _estimate(im["files"], im["K"], capsys, "--variant", "Sp-Df-fp-end", "--checkpoint", df, "--superpoint", sp)
    direct = json.loads(out)
    assert via_model.pop("model") == "models:/deepfepe@best"
    assert set(via_model.pop("checkpoints")) == set(direct.pop("checkpoints")) == {"superpoint", "deepf"}
    assert via_model == direct
    assert via_model["variant"] == "Sp-Df-fp-end"


def test_registered_pose_model_predicts_through_mlflow_with_its_signature(images, registered, capsys):
    import mlflow
    import pandas as pd
    import torch

    torch.set_num_threads(1)  # as the CLI runs below: the same float results

    im = images["kitti"]
    fx, fy, cx, cy = (float(v) for v in im["K"].split(","))
    info = mlflow.models.get_model_info("models:/deepfepe@default-Sp-Df-fp-end-seed0")
    assert info.signature.inputs.input_names() == ["image1", "image2", "fx", "fy", "cx", "cy"]
    assert info.signature.outputs.input_names()[:3] == ["ok", "rotation_angle_deg", "R_00"]
    model = mlflow.pyfunc.load_model("models:/deepfepe@best")
    got = model.predict(pd.DataFrame([{"image1": im["files"][0], "image2": im["files"][1], "fx": fx, "fy": fy, "cx": cx, "cy": cy}]))
    code, out, _ = run(["estimate", *im["files"], "--intrinsics", im["K"], "--model", "models:/deepfepe@best"], capsys)
    o = json.loads(out)
    assert len(got) == 1 and bool(got["ok"][0]) == o["ok"] and int(got["matches"][0]) == o["matches"]
    if o["ok"]:
        np.testing.assert_allclose(got[[f"R_{i}{j}" for i in range(3) for j in range(3)]].to_numpy()[0], np.ravel(o["R"]), atol=1e-9)
    det = mlflow.pyfunc.load_model("models:/deepfepe-superpoint@default").predict(pd.DataFrame({"image": [im["files"][0]]}))
    assert list(det.columns) == ["image_index", "x", "y"] and len(det) == o["keypoints"][0]


def test_estimate_model_errors_are_one_line(images, registered, capsys):
    im = images["kitti"]
    for uri, words in (("models:/deepfepe@nope", "models:/deepfepe@nope"),
                       ("models:/deepfepe-superpoint@default", "detector model, not a pose model")):
        code, out, err = run(["estimate", *im["files"], "--intrinsics", im["K"], "--model", uri], capsys)
        assert code == 2 and out == "" and words in err and "Traceback" not in err, err
    code, _, err = run(["estimate", *im["files"], "--intrinsics", im["K"], "--model", "models:/deepfepe@best", "--variant", "Si-Df-fp"], capsys)
    assert code == 2 and "is variant Sp-Df-fp-end" in err


@pytest.mark.parametrize("extra", [["--reuse-cache", "base.h5"], ["--reuse-model", "base.pt"]])
def test_cache_reuse_options_go_together(repo, tmp_path, capsys, monkeypatch, extra):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(["cache", "--configfile", str(repo / "params.yaml"), "--features", "superpoint", "--domain", "synth-kitti",
                        "--split", "test", "--out", "o.h5", "--model", "m.pt", *extra], capsys)
    assert code == 2 and "--reuse-cache and --reuse-model go together" in err, err
    assert not (tmp_path / "o.h5").exists()
