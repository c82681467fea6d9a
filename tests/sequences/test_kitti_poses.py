"""Tests for deepfepe.sequences.kitti_poses: file I/O and relative-pose conversions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deepfepe.sequences.kitti_poses import (
    KittiFormatError,
    chain_relative_poses,
    read_kitti_poses,
    relative_poses,
    write_kitti_poses,
)


def random_poses(n: int, seed: int, trans_scale: float = 100.0) -> np.ndarray:
    """(n, 4, 4) random rigid poses (not starting at identity)."""
    rng = np.random.default_rng(seed)
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    T[:, :3, 3] = rng.normal(scale=trans_scale, size=(n, 3))
    T[:, 3, 3] = 1.0
    return T


IDENTITY_ROW = "1 0 0 0 0 1 0 0 0 0 1 0"


# --------------------------------------------------------------------------- I/O


def test_round_trip_is_bit_exact(tmp_path: Path) -> None:
    T = random_poses(50, seed=0)
    # Awkward values: tiny, huge, negative zero, non-terminating binary fractions.
    T[0, :3, 3] = [1e-300, -0.0, 1 / 3]
    T[1, :3, 3] = [1e12 + 0.1, -2.0 / 7.0, 123456.789012345678]
    f = tmp_path / "00.txt"
    write_kitti_poses(f, T)
    back = read_kitti_poses(f)
    assert back.dtype == np.float64 and back.shape == (50, 4, 4)
    assert np.array_equal(back, T)
    # Only the target file is left: the temporary file was renamed away.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["00.txt"]
    # 12 numbers per line, one line per pose.
    lines = f.read_text().splitlines()
    assert len(lines) == 50 and all(len(line.split()) == 12 for line in lines)


def test_write_accepts_3x4_and_overwrites(tmp_path: Path) -> None:
    f = tmp_path / "sub" / "est.txt"  # parent is created
    write_kitti_poses(f, random_poses(3, seed=1))
    T = random_poses(7, seed=2)
    write_kitti_poses(f, T[:, :3, :])
    assert np.array_equal(read_kitti_poses(f), T)
    assert sorted(p.name for p in f.parent.iterdir()) == ["est.txt"]


def test_read_kitti_style_text(tmp_path: Path) -> None:
    # The devkit's own printf("%e") style, including a trailing newline and blank line.
    f = tmp_path / "01.txt"
    f.write_text(
        "1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 "
        "0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 "
        "0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
        "0.000000e+00 0.000000e+00 1.000000e+00 1.500000e+00 "
        "0.000000e+00 1.000000e+00 0.000000e+00 -2.500000e-01 "
        "-1.000000e+00 0.000000e+00 0.000000e+00 3.000000e+00\n\n"
    )
    T = read_kitti_poses(f)
    assert T.shape == (2, 4, 4)
    assert np.array_equal(T[0], np.eye(4))
    expected = np.array([[0, 0, 1, 1.5], [0, 1, 0, -0.25], [-1, 0, 0, 3.0], [0, 0, 0, 1]], float)
    assert np.array_equal(T[1], expected)


def _reflection_row() -> str:
    return "-1 0 0 0 0 1 0 0 0 0 1 0"


BAD_FILES = {
    # name: (file text, line number the error must name)
    "too_few_numbers": (f"{IDENTITY_ROW}\n{IDENTITY_ROW}\n1 0 0 0 0 1 0 0 0 0 1\n", 3),
    "too_many_numbers": (f"{IDENTITY_ROW} 7\n", 1),
    "non_numeric": (f"{IDENTITY_ROW}\n1 0 0 x 0 1 0 0 0 0 1 0\n", 2),
    "comma_decimal": (f"{IDENTITY_ROW}\n1 0 0 0,5 0 1 0 0 0 0 1 0\n", 2),
    "nan": (f"{IDENTITY_ROW}\n1 0 0 nan 0 1 0 0 0 0 1 0\n", 2),
    "inf": (f"{IDENTITY_ROW}\n{IDENTITY_ROW}\n{IDENTITY_ROW}\n1 0 0 0 0 1 0 -inf 0 0 1 0\n", 4),
    "not_orthonormal": (f"{IDENTITY_ROW}\n1.01 0 0 0 0 1 0 0 0 0 1 0\n", 2),
    "reflection": (f"{IDENTITY_ROW}\n{IDENTITY_ROW}\n{_reflection_row()}\n", 3),
    "blank_line_inside": (f"{IDENTITY_ROW}\n\n{IDENTITY_ROW}\n", 2),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_malformed_file_names_path_and_line(tmp_path: Path, case: str) -> None:
    text, line = BAD_FILES[case]
    f = tmp_path / f"{case}.txt"
    f.write_text(text)
    with pytest.raises(KittiFormatError) as info:
        read_kitti_poses(f)
    msg = str(info.value)
    assert str(f) in msg
    assert f"line {line}" in msg
    assert info.value.line == line and info.value.path == str(f)
    assert isinstance(info.value, ValueError)


def test_rotation_tolerance_accepts_kitti_precision(tmp_path: Path) -> None:
    # 6 significant digits (as in the KITTI ground truth) is well inside 1e-3.
    R = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    row = np.hstack([np.round(R, 6), [[1.0], [2.0], [3.0]]]).ravel()
    f = tmp_path / "p.txt"
    f.write_text(" ".join(f"{v:e}" for v in row) + "\n")
    assert np.allclose(read_kitti_poses(f)[0, :3, :3], R, atol=1e-6)


def test_missing_file(tmp_path: Path) -> None:
    f = tmp_path / "nope" / "05.txt"
    with pytest.raises(KittiFormatError, match="not found") as info:
        read_kitti_poses(f)
    assert str(f) in str(info.value)


def test_empty_file(tmp_path: Path) -> None:
    f = tmp_path / "empty.txt"
    f.write_text("\n  \n")
    with pytest.raises(KittiFormatError, match="no poses") as info:
        read_kitti_poses(f)
    assert str(f) in str(info.value)


def test_write_rejects_bad_input_and_keeps_old_file(tmp_path: Path) -> None:
    f = tmp_path / "keep.txt"
    T = random_poses(4, seed=3)
    write_kitti_poses(f, T)
    before = f.read_bytes()
    bad = T.copy()
    bad[2, 0, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        write_kitti_poses(f, bad)
    with pytest.raises(ValueError, match="shape"):
        write_kitti_poses(f, T[:, :2, :])
    assert f.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


# ------------------------------------------------------------ relative poses


def test_relative_pose_convention_maps_camera_i_to_camera_i_plus_1() -> None:
    T = random_poses(6, seed=4)
    R, t = relative_poses(T)
    assert R.shape == (5, 3, 3) and t.shape == (5, 3)
    X_world = np.array([3.0, -1.0, 7.0, 1.0])
    for i in range(5):
        x_i = np.linalg.solve(T[i], X_world)[:3]  # camera-i coordinates
        x_j = np.linalg.solve(T[i + 1], X_world)[:3]
        np.testing.assert_allclose(R[i] @ x_i + t[i], x_j, atol=1e-10)
        # [R|t] = inv(T[i+1]) @ T[i]
        ref = np.linalg.inv(T[i + 1]) @ T[i]
        np.testing.assert_allclose(R[i], ref[:3, :3], atol=1e-12)
        np.testing.assert_allclose(t[i], ref[:3, 3], atol=1e-10)


def test_chain_inverts_relative() -> None:
    T = random_poses(30, seed=5)
    R, t = relative_poses(T)
    chained = chain_relative_poses(R, t, unit_translation=False)
    assert chained.shape == (30, 4, 4)
    # The chain starts at identity, i.e. it is the trajectory expressed in frame 0.
    np.testing.assert_allclose(chained, np.linalg.inv(T[0]) @ T, atol=1e-9)
    np.testing.assert_array_equal(chained[0], np.eye(4))


def test_relative_inverts_chain() -> None:
    rng = np.random.default_rng(6)
    R = Rotation.random(20, random_state=rng).as_matrix()
    t = rng.normal(size=(20, 3))
    R2, t2 = relative_poses(chain_relative_poses(R, t, unit_translation=False))
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-12)


def test_chain_unit_translation() -> None:
    rng = np.random.default_rng(7)
    R = Rotation.random(15, random_state=rng).as_matrix()
    t = rng.normal(size=(15, 3)) * rng.uniform(0.01, 100, size=(15, 1))
    T = chain_relative_poses(R, t, unit_translation=True)
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(steps, 1.0, rtol=1e-12)
    # Same as chaining the pre-normalised translations.
    ref = chain_relative_poses(R, t / np.linalg.norm(t, axis=1, keepdims=True), False)
    np.testing.assert_allclose(T, ref, atol=1e-12)


def test_chain_zero_step_raises() -> None:
    R = np.repeat(np.eye(3)[None], 3, axis=0)
    t = np.array([[0, 0, 1.0], [0, 0, 0], [1.0, 0, 0]])
    with pytest.raises(ValueError, match="step 1"):
        chain_relative_poses(R, t, unit_translation=True)
    # Without normalisation a standing-still step is fine.
    T = chain_relative_poses(R, t, unit_translation=False)
    np.testing.assert_allclose(T[2, :3, 3], T[1, :3, 3])


def test_chain_empty_and_bad_shapes() -> None:
    T = chain_relative_poses(np.zeros((0, 3, 3)), np.zeros((0, 3)), unit_translation=True)
    np.testing.assert_array_equal(T, np.eye(4)[None])
    with pytest.raises(ValueError):
        chain_relative_poses(np.zeros((2, 3, 3)), np.zeros((3, 3)), unit_translation=False)
    with pytest.raises(ValueError):
        relative_poses(np.zeros((3, 3, 4)))
