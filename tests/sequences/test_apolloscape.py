"""`deepfepe convert-apolloscape`: a tiny road folder written in ApolloScape's two layouts from
rendered frames with known poses; after conversion the pipeline's loader gives back exactly those
relative poses, the camera's scaled intrinsics and the record mapping, and images without a pose
are reported and left out."""
from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deepfepe.config import load_params
from deepfepe.sequences.apolloscape import CAMERAS, euler_to_rotation, read_pose_file
from deepfepe.sequences.kitti import load_sequence
from deepfepe.sequences.kitti_poses import relative_poses
from deepfepe.scenes.synth import make_renderer
from tests.conftest import run_cli

REPO = Path(__file__).resolve().parents[2]


pytestmark = pytest.mark.usefixtures("keep_thread_settings")


run = run_cli


def _euler(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll) (scipy's intrinsic 'ZYX')."""
    yaw, pitch, roll = Rotation.from_matrix(R).as_euler("ZYX")
    return roll, pitch, yaw


@pytest.fixture(scope="module")
def road(tmp_path_factory):
    """Road folder with a self-localization record (Euler rows, map-frame offset, one image without
    a pose) and a scene-parsing record (4x4 rows), both camera 5, frames 338x270 (a tenth of 3384x2710)."""
    d = tmp_path_factory.mktemp("apollo") / "Road11"
    p = load_params([REPO / "params.yaml", REPO / "workflow/params/ci.yaml"])
    dom = p["domains"]["synth-kitti"]
    dom["render"]["image_size"] = [270, 338]
    dom["render"]["intrinsics"] = [230.5, 230.6, 168.6, 135.5]
    renderer, poses, _ = make_renderer(dom, "09")
    offset = np.eye(4)
    offset[:3, :3] = euler_to_rotation(0.01, -0.02, 1.3)
    offset[:3, 3] = [-12234.5, 3645.25, 38.5]  # map coordinates, as ApolloScape's
    truth = {}
    # Self-localization layout: image/<day>/<Record>/Camera 5, pose/<day>/<Record>/Camera 5.txt.
    img_dir = d / "image" / "GZ20180310B" / "Record001" / "Camera 5"
    img_dir.mkdir(parents=True)
    rows, T1 = [], []
    for i in range(6):
        name = f"180310_0212{18 + i:02d}{250 + 100 * i:03d}_Camera_5.jpg"
        img, _ = renderer.render(poses[i])
        cv2.imwrite(str(img_dir / name), img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        T = offset @ poses[i]
        if i != 3:  # frame 3 has no pose row
            r, pt, y = _euler(T[:3, :3])
            rows.append(f"{name}  " + ",".join(repr(float(v)) for v in (r, pt, y, *T[:3, 3])))
            T1.append(T)
    (d / "pose" / "GZ20180310B" / "Record001").mkdir(parents=True)
    (d / "pose" / "GZ20180310B" / "Record001" / "Camera 5.txt").write_text("\n".join(rows) + "\n")
    truth["GZ20180310B/Record001"] = np.stack(T1)
    # Scene-parsing layout: ColorImage/<Record>/Camera 5, Pose/<Record>/Camera 5/pose.txt.
    img_dir = d / "ColorImage" / "Record007" / "Camera 5"
    img_dir.mkdir(parents=True)
    (d / "Pose" / "Record007" / "Camera 5").mkdir(parents=True)
    rows, T2 = [], []
    for i in range(10, 14):
        name = f"170927_0714{i:02d}000_Camera_5.jpg"
        img, _ = renderer.render(poses[i])
        cv2.imwrite(str(img_dir / name), img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        T = offset @ poses[i]
        rows.append(" ".join(repr(float(v)) for v in T.ravel()) + f" {name}")
        T2.append(T)
    (d / "Pose" / "Record007" / "Camera 5" / "pose.txt").write_text("\n".join(rows) + "\n")
    truth["Record007"] = np.stack(T2)
    return d, truth


def test_euler_convention_is_zyx():
    R = euler_to_rotation(0.1, -0.2, 0.3)
    assert np.allclose(R, Rotation.from_euler("ZYX", [0.3, -0.2, 0.1]).as_matrix(), atol=1e-12)


def test_converted_records_give_back_their_relative_poses(road, tmp_path, capsys):
    src, truth = road
    code, out, err = run(["convert-apolloscape", str(src), str(tmp_path / "kitti"), "--quiet"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["missing_poses"] == 1 and "1 image(s) without a pose left out" in err and "180310_021221550_Camera_5.jpg" in err
    mapping = json.loads((tmp_path / "kitti" / "mapping.json").read_text())
    assert {s: m["record"] for s, m in mapping.items()} == {"00": "GZ20180310B/Record001", "01": "Record007"}
    assert mapping["00"]["missing_poses"] == ["180310_021221550_Camera_5.jpg"]
    for seq, m in mapping.items():
        s = load_sequence(tmp_path / "kitti", seq)
        want = truth[m["record"]]
        assert len(s) == len(want) == m["frames"]
        R, t = relative_poses(s.poses)
        R0, t0 = relative_poses(want)
        np.testing.assert_allclose(R, R0, atol=1e-9)
        np.testing.assert_allclose(t, t0, atol=1e-6)
        np.testing.assert_allclose(s.poses[0], np.eye(4), atol=1e-9)
        # Camera 5's intrinsics at a tenth of 3384x2710 (pixel centres at integers).
        fx, fy, cx, cy = CAMERAS[5]
        sx, sy = 338 / 3384, 270 / 2710
        np.testing.assert_allclose(s.K, [[fx * sx, 0, (cx + 0.5) * sx - 0.5], [0, fy * sy, (cy + 0.5) * sy - 0.5], [0, 0, 1]], rtol=1e-9)
        assert s.image_size == (270, 338)
    times = (tmp_path / "kitti" / "sequences" / "00" / "times.txt").read_text().split()
    np.testing.assert_allclose([float(x) for x in times], [0.0, 1.1, 2.2, 4.4, 5.5], atol=1e-6)


def test_resize_and_record_selection(road, tmp_path, capsys):
    src, truth = road
    code, out, err = run(["convert-apolloscape", str(src), str(tmp_path / "k"), "--records", "Record007", "--resize", "160x128",
                          "--quiet"], capsys)
    assert code == 0, err
    mapping = json.loads((tmp_path / "k" / "mapping.json").read_text())
    assert list(mapping) == ["00"] and mapping["00"]["record"] == "Record007"
    s = load_sequence(tmp_path / "k", "00")
    assert s.image_size == (128, 160)
    assert s.K[0, 0] == pytest.approx(CAMERAS[5][0] * 160 / 3384) and s.K[1, 1] == pytest.approx(CAMERAS[5][1] * 128 / 2710)


@pytest.mark.parametrize("argv, message", [
    (["--camera", "3"], "intrinsics are known for cameras [5, 6]"),
    (["--camera", "6"], "no 'Camera 6' image folder"),
    (["--records", "Record999"], "records not found for camera 5"),
    (["--resize", "800"], "--resize: expected WIDTHxHEIGHT"),
])
def test_bad_input_is_a_clear_error(road, tmp_path, capsys, argv, message):
    src, _ = road
    code, out, err = run(["convert-apolloscape", str(src), str(tmp_path / "x"), "--quiet", *argv], capsys)
    assert code == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def test_malformed_pose_row_names_file_and_line(tmp_path):
    f = tmp_path / "Camera 5.txt"
    f.write_text("a.jpg 0.1,0.2,0.3,1,2,3\nb.jpg 0.1,0.2\n")
    with pytest.raises(ValueError, match=r"Camera 5.txt:2: expected an image name and 6"):
        read_pose_file(f)
    f.write_text(" ".join(["1.0"] * 16) + " c.jpg\n")
    assert read_pose_file(f)["c.jpg"].shape == (4, 4)
    assert math.isclose(read_pose_file(f)["c.jpg"][3, 3], 1.0)
