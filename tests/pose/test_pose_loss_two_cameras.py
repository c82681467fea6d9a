"""The DeepF pose-loss (deepfepe.pose.losses: pose_candidates, pose_loss) with two different cameras.

The other loss tests use one camera for both views, where E = K^T F K cannot tell K1 from K2.
Here K1 != K2 (focal lengths and principal points). References: the ground-truth (R, t) of
synthetic scenes, the closed form F = K2^-T [t]x R K1^-1, scipy rotation angles and
cv2.recoverPose on the normalised matches.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from deepfepe.pose.losses import pose_candidates, pose_loss
from tests.pose import synthetic_two_view as S

K2_OTHER = np.array([[200.0, 0.0, 201.0], [0.0, 203.0, 61.0], [0.0, 0.0, 1.0]])
SEEDS = range(4)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two directions (sign-sensitive) by atan2, accurate near 0."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.rad2deg(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)))


def _scenes() -> list[S.TwoView]:
    return [S.make_scene(20 + s, n=60, noise_px=0.0, outlier_frac=0.0, K1=S.K_KITTI, K2=K2_OTHER) for s in SEEDS]


def _batch(scenes: list[S.TwoView]) -> dict[str, torch.Tensor]:
    """Ground-truth F (any scale and sign), cameras, poses and exact matches, float64."""
    def stack(xs) -> torch.Tensor:
        return torch.tensor(np.stack(xs), dtype=torch.float64)

    return {
        "F": stack([(-1) ** i * (i + 0.5) * S.fundamental(sc.R, sc.t, sc.K1, sc.K2) for i, sc in enumerate(scenes)]),
        "K1": stack([sc.K1 for sc in scenes]), "K2": stack([sc.K2 for sc in scenes]),
        "R": stack([sc.R for sc in scenes]), "t": stack([sc.t for sc in scenes]),
        "pts1": stack([sc.x1 for sc in scenes]), "pts2": stack([sc.x2 for sc in scenes]),
        "valid": torch.ones(len(scenes), len(scenes[0].x1), dtype=torch.bool),
    }


def test_candidates_of_the_true_f_of_two_cameras_contain_the_true_pose():
    """Exactly one of the four candidates of the true F is (R, t / |t|), to 1e-6 degrees, and it is
    the pose cv2.recoverPose picks from the true E on the normalised matches."""
    for sc in _scenes():
        F = S.fundamental(sc.R, sc.t, sc.K1, sc.K2)
        Rc, tc = pose_candidates(torch.tensor(F), torch.tensor(sc.K1), torch.tensor(sc.K2))
        assert Rc.shape == (4, 3, 3) and tc.shape == (4, 3)
        err = [(S.rotation_error_deg(Rc[k].numpy(), sc.R), _angle_deg(tc[k].numpy(), sc.t)) for k in range(4)]
        hits = [k for k, (er, et) in enumerate(err) if er < 1e-6 and et < 1e-6]
        assert len(hits) == 1, err
        n1 = cv2.undistortPoints(sc.x1[:, None], sc.K1, None)
        n2 = cv2.undistortPoints(sc.x2[:, None], sc.K2, None)
        n_good, R_cv, t_cv, _ = cv2.recoverPose(S.skew(sc.t) @ sc.R, n1, n2, np.eye(3))
        assert n_good == len(sc.x1)
        np.testing.assert_allclose(Rc[hits[0]].numpy(), R_cv, atol=1e-9)
        np.testing.assert_allclose(tc[hits[0]].numpy(), t_cv.ravel(), atol=1e-9)


@pytest.mark.parametrize("rule", ["closest_to_gt", "cheirality"])
def test_pose_loss_is_zero_at_the_true_f_of_two_cameras(rule: str):
    """pose_loss of the true F is ~0 with K1 != K2, for both selection rules; the same F with the
    cameras swapped is not (the input is sensitive to which camera is which)."""
    b = _batch(_scenes())
    F = torch.stack([b["F"], 1e-3 * b["F"]], 1)  # (B, D = 2, 3, 3)
    kw = dict(rule=rule, pts1=b["pts1"], pts2=b["pts2"], valid=b["valid"])
    loss, stats = pose_loss(F, b["K1"], b["K2"], b["R"], b["t"], c_r=1.0, c_t=1.0, **kw)
    assert loss.item() < 1e-12
    assert stats["rot_err_deg"] < 1e-6 and stats["trans_err_deg"] < 1e-6
    swapped, st = pose_loss(F, b["K2"], b["K1"], b["R"], b["t"], c_r=1.0, c_t=1.0, **kw)
    assert swapped.item() > 1e-3 and st["rot_err_deg"] > 0.1, st
