"""KITTI odometry pose files (``poses/XX.txt``) and relative-pose conversions.

File format: one frame per line, 12 whitespace-separated numbers, the row-major
3x4 matrix ``[R | p]`` of ``T_w_c``, the pose of camera 0 in the world frame
(camera-to-world: ``x_world = R @ x_cam + p``).  The world frame is the camera
frame of the first frame, so the first row is normally the identity.

Relative-pose convention used throughout the package: for consecutive frames
``i -> i+1`` the pair ``(R, t)`` maps camera-i coordinates to camera-(i+1)
coordinates, ``x_{i+1} = R @ x_i + t``, i.e.
``[R | t] = inv(T_w_c[i+1]) @ T_w_c[i]``.  This is the motion an essential
matrix between image i and image i+1 describes (``E = [t]_x R``).
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Union

import numpy as np

PathLike = Union[str, "os.PathLike[str]"]

__all__ = [
    "KittiFormatError",
    "read_kitti_poses",
    "write_kitti_poses",
    "relative_poses",
    "chain_relative_poses",
]

# Tolerance on max|R R^T - I|.  KITTI ground truth is printed with 6-7
# significant digits, so its rotations are orthonormal only to ~1e-6.
_ORTHONORMAL_TOL = 1e-3
# Below this norm a translation direction is meaningless (essential-matrix
# translations are unit vectors, so such a step is a failed estimate).
_MIN_STEP_NORM = 1e-12


class KittiFormatError(ValueError):
    """A KITTI pose file is missing or malformed.

    The message names the file and (where one applies) the 1-based line; both
    are also available as the attributes ``path`` and ``line``.
    """

    def __init__(self, message: str, path: PathLike | None = None, line: int | None = None):
        super().__init__(message)
        self.path = None if path is None else str(path)
        self.line = line


def _fail(path: Path, line: int | None, what: str) -> KittiFormatError:
    where = f"{path}" if line is None else f"{path}, line {line}"
    return KittiFormatError(f"{where}: {what}", path=path, line=line)


def read_kitti_poses(path: PathLike) -> np.ndarray:
    """Read a KITTI odometry pose file.

    Args:
        path: the ``poses/XX.txt`` file (or an estimate in the same format).

    Returns:
        ``(N, 4, 4)`` float64 camera-to-world poses ``T_w_c``; the last row of
        each is ``[0, 0, 0, 1]``.

    Raises:
        KittiFormatError: missing/unreadable file, no poses, a blank line
            before the last pose, a row without exactly 12 numbers, a
            non-numeric or non-finite value, or a rotation block that is not
            orthonormal within 1e-3 or has det != +1.  The message names the
            file and the 1-based line.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise _fail(p, None, "pose file not found") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(p, None, f"cannot read pose file ({exc})") from exc

    lines = text.splitlines()
    # Trailing blank lines are harmless; a blank line in the middle would
    # silently shift every later frame index, so it is an error.
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise _fail(p, None, "pose file contains no poses")

    rows = np.empty((len(lines), 12), dtype=np.float64)
    for k, line in enumerate(lines):
        lineno = k + 1
        tokens = line.split()
        if len(tokens) != 12:
            raise _fail(p, lineno, f"expected 12 numbers, found {len(tokens)}")
        for c, tok in enumerate(tokens):
            try:
                v = float(tok)
            except ValueError:
                raise _fail(p, lineno, f"value {c + 1} is not a number: {tok!r}") from None
            if not np.isfinite(v):
                raise _fail(p, lineno, f"value {c + 1} is not finite: {tok!r}")
            rows[k, c] = v

    poses = np.zeros((len(lines), 4, 4), dtype=np.float64)
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    poses[:, 3, 3] = 1.0

    rot = poses[:, :3, :3]
    ortho_err = np.abs(rot @ np.swapaxes(rot, 1, 2) - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero(ortho_err > _ORTHONORMAL_TOL)
    if bad.size:
        k = int(bad[0])
        raise _fail(p, k + 1, f"rotation block is not orthonormal "
                              f"(max |R R^T - I| = {ortho_err[k]:.3g} > {_ORTHONORMAL_TOL:g})")
    det = np.linalg.det(rot)
    # Orthonormality already holds, so det is close to +1 or -1; negative = reflection.
    bad = np.flatnonzero(det <= 0.0)
    if bad.size:
        k = int(bad[0])
        raise _fail(p, k + 1, f"rotation block has det = {det[k]:.6g}, expected +1")
    return poses


def _format_value(v: float) -> str:
    # Shortest string that parses back to the same float64: bit-exact round trip.
    return np.format_float_scientific(v, unique=True, trim="0", exp_digits=2)


def write_kitti_poses(path: PathLike, poses: np.ndarray) -> None:
    """Write poses in KITTI format, atomically.

    The text goes to a temporary file in the destination directory which then
    replaces ``path`` with ``os.replace``, so readers never see a partial file
    and a failed write leaves an existing file untouched.  Values are written
    with the shortest representation that round-trips float64 exactly.

    Args:
        path: destination file; its parent directory is created if needed.
        poses: ``(N, 4, 4)`` or ``(N, 3, 4)`` camera-to-world poses.

    Raises:
        ValueError: wrong shape or non-finite values (nothing is written).
    """
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"poses must have shape (N, 4, 4) or (N, 3, 4), got {arr.shape}")
    if not np.all(np.isfinite(arr[:, :3, :])):
        raise ValueError("poses contain non-finite values")

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    body = "".join(
        " ".join(_format_value(v) for v in row) + "\n" for row in arr[:, :3, :].reshape(-1, 12)
    )
    tmp = p.parent / f".{p.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp"
    # os.open with 0o666 lets the umask decide permissions, like a plain open().
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(body)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _as_pose_stack(poses: np.ndarray, name: str = "poses") -> np.ndarray:
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (N, 4, 4), got {arr.shape}")
    return arr


def relative_poses(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Consecutive relative motions of a camera-to-world trajectory.

    Args:
        poses: ``(N, 4, 4)`` camera-to-world poses ``T_w_c``, N >= 1.

    Returns:
        ``R`` of shape ``(N-1, 3, 3)`` and ``t`` of shape ``(N-1, 3)`` with
        ``[R[i] | t[i]] = inv(T_w_c[i+1]) @ T_w_c[i]``: they map camera-i
        coordinates to camera-(i+1) coordinates.
    """
    T = _as_pose_stack(poses)
    if T.shape[0] < 1:
        raise ValueError("poses must contain at least one pose")
    R_a, p_a = T[:-1, :3, :3], T[:-1, :3, 3]
    R_b, p_b = T[1:, :3, :3], T[1:, :3, 3]
    # Rigid inverse of T_b written out: inv(T_b) = [R_b^T | -R_b^T p_b].
    R_bT = np.swapaxes(R_b, 1, 2)
    R = R_bT @ R_a
    t = np.einsum("nij,nj->ni", R_bT, p_a - p_b)
    return R, t


def chain_relative_poses(R: np.ndarray, t: np.ndarray, unit_translation: bool) -> np.ndarray:
    """Integrate relative motions into camera-to-world poses (inverse of `relative_poses`).

    Args:
        R: ``(M, 3, 3)`` rotations, camera-i -> camera-(i+1) (see module docstring).
        t: ``(M, 3)`` translations, same convention.
        unit_translation: if True every ``t[i]`` is rescaled to unit length
            first, as the DeepFEPE visual-odometry evaluation does for
            scale-free (essential-matrix) estimates; the camera then moves
            exactly 1 unit per frame.

    Returns:
        ``(M+1, 4, 4)`` poses ``T_w_c`` with ``T[0] = I`` and
        ``T[i+1] = T[i] @ inv([R[i] | t[i]])``.

    Raises:
        ValueError: bad shapes, non-finite input, or (with unit_translation)
            a step whose translation norm is below 1e-12.
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"R must have shape (M, 3, 3), got {R.shape}")
    if t.shape != (R.shape[0], 3):
        raise ValueError(f"t must have shape ({R.shape[0]}, 3), got {t.shape}")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise ValueError("R and t must be finite")
    if unit_translation:
        norms = np.linalg.norm(t, axis=1)
        zero = np.flatnonzero(norms < _MIN_STEP_NORM)
        if zero.size:
            raise ValueError(
                f"step {int(zero[0])} has a zero-norm translation ({norms[zero[0]]:.3g}); "
                "cannot normalise it to unit length"
            )
        t = t / norms[:, None]

    M = R.shape[0]
    # Inverse step inv([R|t]) = [R^T | -R^T t] = pose of camera i+1 in camera i.
    step = np.zeros((M, 4, 4))
    step[:, :3, :3] = np.swapaxes(R, 1, 2)
    step[:, :3, 3] = -np.einsum("nji,nj->ni", R, t)
    step[:, 3, 3] = 1.0

    out = np.empty((M + 1, 4, 4))
    out[0] = np.eye(4)
    for i in range(M):  # sequential by nature: each pose depends on the previous one
        out[i + 1] = out[i] @ step[i]
    return out
