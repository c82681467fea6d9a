"""`deepfepe trajectory`: visual odometry over a folder of images or a video. On a rendered
sequence it gives the vo stage's trajectory and KITTI metric for the same variant; bad input
(an empty folder, frames of mixed sizes, an undecodable frame) is a one-line error that writes
nothing."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from deepfepe.config import load_params
from deepfepe.sequences.kitti import load_sequence
from deepfepe.sequences.kitti_poses import read_kitti_poses
from deepfepe.scenes.synth import render_sequence
from deepfepe.evaluate.pose_eval import estimate_pairs
from deepfepe.evaluate.vo import evaluate_vo
from deepfepe.features.correspondences import build_cache
from tests.conftest import run_cli

REPO = Path(__file__).resolve().parents[1]
PARAMS = str(REPO / "params.yaml")
CI = str(REPO / "workflow" / "params" / "ci.yaml")


pytestmark = pytest.mark.usefixtures("keep_thread_settings")


run = run_cli


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A 40-frame rendered test sequence, and the vo stage's result for Si-Ran on it (cache ->
    evaluate -> vo, the pipeline's own path)."""
    d = tmp_path_factory.mktemp("trajectory")
    overlay = d / "overlay.yaml"
    overlay.write_text(yaml.safe_dump({"profile": "traj", "domains": {"synth-kitti": {
        "splits": {"test": ["09"]}, "render": {"frames": {"test": 40}}}}}))
    files = [PARAMS, CI, str(overlay)]
    p = load_params(files)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(d)
        render_sequence(p, "synth-kitti", "09", progress=False)
        build_cache(p, "sift", "synth-kitti", "test", d / "cache.h5", progress=False)
        estimate_pairs(p, "Si-Ran", d / "cache.h5", progress=False).to_csv(d / "pairs.csv", index=False)
        vo = evaluate_vo(p, d / "pairs.csv", d / "vo")
    root = d / "data" / "traj" / "scenes" / "synth-kitti"
    seq = load_sequence(root, "09")
    K = seq.K
    return {"dir": d, "files": files, "images": root / "sequences" / "09" / "image_2", "gt": root / "poses" / "09.txt",
            "K": f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", "vo": vo["09"], "vo_poses": d / "vo" / "09.txt"}


def _trajectory(r, capsys, source, out, *extra):
    return run(["trajectory", str(source), "--intrinsics", r["K"], "--configfile", *r["files"], "--quiet",
                "--out", str(out), *extra], capsys)


def test_trajectory_equals_the_vo_stage_on_a_rendered_sequence(rendered, tmp_path, capsys):
    out = tmp_path / "traj.txt"
    code, stdout, err = _trajectory(rendered, capsys, rendered["images"], out, "--variant", "Si-Ran",
                                    "--gt", str(rendered["gt"]), "--plot", str(tmp_path / "traj.png"))
    assert code == 0, err
    res = json.loads(stdout)
    np.testing.assert_allclose(read_kitti_poses(out), read_kitti_poses(rendered["vo_poses"]), atol=1e-9)
    assert res["kitti_metric"]["t_err_percent"] == pytest.approx(rendered["vo"]["t_err_percent"], rel=1e-9)
    assert res["kitti_metric"]["r_err_deg_per_100m"] == pytest.approx(rendered["vo"]["r_err_deg_per_100m"], rel=1e-9)
    assert res["kitti_metric"]["num_segments"] == rendered["vo"]["num_segments"]
    assert res["frames"] == 40 and res["failed_pairs"] == rendered["vo"]["n_failed"]
    pairs = (tmp_path / "traj.pairs.csv").read_text().splitlines()
    assert pairs[0].split(",")[:6] == ["frame1", "frame2", "name1", "name2", "matches", "correspondences"] and len(pairs) == 40
    assert res["inliers"]["min"] >= 8
    assert cv2.imread(str(tmp_path / "traj.png")) is not None


def test_step_length_scales_the_trajectory(rendered, tmp_path, capsys):
    assert _trajectory(rendered, capsys, rendered["images"], tmp_path / "a.txt", "--step-m", "0.9")[0] == 0
    steps = np.linalg.norm(np.diff(read_kitti_poses(tmp_path / "a.txt")[:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(steps, 0.9, rtol=1e-9)


def test_video_input_gives_the_folder_s_trajectory(rendered, tmp_path, capsys):
    """A lossless video of the frames (FFV1 when OpenCV's build writes it, else MJPG at top quality)
    gives the same trajectory as the folder, up to the codec's rounding."""
    frames = sorted(rendered["images"].iterdir())
    first = cv2.imread(str(frames[0]))
    video = tmp_path / "drive.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (first.shape[1], first.shape[0]))
    if not w.isOpened():
        pytest.skip("this OpenCV build writes no FFV1 video")
    for f in frames:
        w.write(cv2.imread(str(f)))
    w.release()
    code, stdout, err = _trajectory(rendered, capsys, video, tmp_path / "v.txt")
    if code != 0 and "cannot read it as a video" in err:
        pytest.skip("this OpenCV build reads no FFV1 video")
    assert code == 0, err
    assert json.loads(stdout)["frames"] == 40
    np.testing.assert_allclose(read_kitti_poses(tmp_path / "v.txt"), read_kitti_poses(rendered["vo_poses"]), atol=1e-6)


def _no_output(tmp_path: Path) -> bool:
    return not any(p.name.startswith("out") for p in tmp_path.iterdir())


def test_empty_folder_is_a_clear_error(rendered, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("not an image")
    code, out, err = _trajectory(rendered, capsys, empty, tmp_path / "out.txt")
    assert code == 2 and "no images" in err and str(empty) in err and "Traceback" not in err
    assert _no_output(tmp_path)


def test_mixed_sizes_are_a_clear_error(rendered, tmp_path, capsys):
    mixed = tmp_path / "mixed"
    shutil.copytree(rendered["images"], mixed)
    small = cv2.resize(cv2.imread(str(mixed / "000010.png")), (200, 64))
    cv2.imwrite(str(mixed / "000010.png"), small)
    code, out, err = _trajectory(rendered, capsys, mixed, tmp_path / "out.txt")
    assert code == 2 and "000010.png is 200x64 pixels" in err and "000000.png is 416x128" in err
    assert _no_output(tmp_path)


def test_undecodable_frame_is_a_clear_error(rendered, tmp_path, capsys):
    broken = tmp_path / "broken"
    shutil.copytree(rendered["images"], broken)
    (broken / "000007.png").write_bytes(b"\x89PNG truncated")
    code, out, err = _trajectory(rendered, capsys, broken, tmp_path / "out.txt")
    assert code == 2 and "cannot decode image" in err and "000007.png" in err
    assert _no_output(tmp_path)


def test_one_frame_and_bad_step_length_are_clear_errors(rendered, tmp_path, capsys):
    one = tmp_path / "one"
    one.mkdir()
    shutil.copy(rendered["images"] / "000000.png", one)
    code, _, err = _trajectory(rendered, capsys, one, tmp_path / "out.txt")
    assert code == 2 and "at least two" in err
    code, _, err = _trajectory(rendered, capsys, rendered["images"], tmp_path / "out.txt", "--step-m", "-1")
    assert code == 2 and "step length" in err
    assert _no_output(tmp_path)
