"""Figure helpers: the CDF is the empirical distribution; epipolar lines are clipped to the image."""
from __future__ import annotations

import numpy as np
import pytest
import pandas as pd

from deepfepe.report.figures import _line_segment, cdf_points, error_cdf_figure, fundamental


def test_cdf_points_is_the_empirical_distribution():
    x, y = cdf_points(np.array([3.0, 0.5, 0.0, 2.0]))
    np.testing.assert_array_equal(x, [1e-3, 0.5, 2.0, 3.0])
    np.testing.assert_array_equal(y, [0.25, 0.5, 0.75, 1.0])
    # Fraction below a threshold read off the curve equals the inlier ratio.
    e = np.random.default_rng(0).exponential(1.0, 1000)
    x, y = cdf_points(e)
    assert abs(y[np.searchsorted(x, 1.0) - 1] - np.mean(e < 1.0)) < 1e-12


def test_line_segment_endpoints_lie_on_the_line_inside_the_image():
    l = np.array([1.0, -2.0, 30.0])  # x - 2y + 30 = 0
    xs, ys = _line_segment(l, 200, 100)
    assert np.allclose(l[0] * xs + l[1] * ys + l[2], 0)
    assert ((xs >= 0) & (xs <= 199) & (ys >= 0) & (ys <= 99)).all()
    assert _line_segment(np.array([0.0, 1.0, 500.0]), 200, 100) is None  # y = -500: outside


def test_fundamental_satisfies_the_epipolar_constraint():
    K = np.array([[241.0, 0, 207.5], [0, 241.0, 63.5], [0, 0, 1]])
    a = np.deg2rad(2.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    t = np.array([0.1, 0.0, -0.9])
    X1 = np.array([[1.0, 0.5, 12.0], [-3.0, 1.0, 20.0], [2.0, -1.0, 8.0]])
    X2 = X1 @ R.T + t
    x1 = (X1 @ K.T)[:, :2] / X1[:, 2:]
    x2 = (X2 @ K.T)[:, :2] / X2[:, 2:]
    F = fundamental(R, t, K, K)
    h = lambda x: np.hstack([x, np.ones((len(x), 1))])
    assert np.abs(np.sum(h(x2) * (h(x1) @ F.T), 1)).max() < 1e-9 * np.abs(F).max() * 1e4


def test_error_cdf_figure_writes_a_png(tmp_path):
    df = pd.DataFrame({"rot_err_deg": [0.01, 0.1, 1.0], "trans_err_deg": [0.5, 1.0, 5.0]})
    out = tmp_path / "f" / "cdf.png"
    error_cdf_figure({"A": df, "B": df * 2}, "synth-kitti", out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.parent.iterdir() if p.name != "cdf.png"]  # no temporary left behind


def test_cdf_table_is_the_fraction_of_pairs_at_or_below_each_threshold(tmp_path):
    from deepfepe.report.figures import cdf_table, write_cdf_tables

    rng = np.random.default_rng(0)
    a = pd.DataFrame({"rot_err_deg": rng.lognormal(-2, 1, 200), "trans_err_deg": rng.lognormal(0, 1, 200)})
    b = pd.DataFrame({"rot_err_deg": np.r_[rng.lognormal(-1, 1, 49), 180.0], "trans_err_deg": rng.lognormal(1, 1, 50)})
    t = cdf_table({"A": a, "B": b}, "rot_err_deg")
    assert list(t.columns) == ["threshold_deg", "A", "B"] and len(t) == 121
    assert t["threshold_deg"].iloc[0] == pytest.approx(1e-3) and t["threshold_deg"].iloc[-1] == pytest.approx(180.0)
    for x, fa, fb in t.itertuples(index=False):
        assert fa == np.mean(a["rot_err_deg"] <= x) and fb == np.mean(b["rot_err_deg"] <= x)
    assert t["B"].iloc[-1] == 1.0 and t["B"].iloc[-2] < 1.0, "a failed pair (180 deg) counts only at 180"
    outs = {"rotation": tmp_path / "p" / "cdf_rotation_x.csv", "translation": tmp_path / "p" / "cdf_translation_x.csv"}
    write_cdf_tables({"A": a, "B": b}, outs)
    back = pd.read_csv(outs["translation"])
    np.testing.assert_allclose(back[["A", "B"]], cdf_table({"A": a, "B": b}, "trans_err_deg")[["A", "B"]], rtol=1e-6)


def test_training_curve_tables_share_steps_within_a_kind(monkeypatch):
    from deepfepe import tracking
    from deepfepe.report import paper_figures

    hist = {("pe_train", "Si-Df-f", "loss"): [(1, 0.5), (2, 0.4)], ("pe_train", "Si-Df-p", "loss"): [(1, 0.9), (2, 0.7)],
            ("pe_train", "Si-Df-f", "val_score"): [(2, 0.3)], ("e2e_train", "Sp-Df-fp-end", "loss"): [(1, 2.0)]}
    monkeypatch.setattr(tracking, "metric_history", lambda stage, v, key, profile, seed: hist.get((stage, v, key), []))
    params = {"profile": "ci", "seeds": [0], "variants": {
        "Si-Ran": {"pose": "ransac", "end_to_end": False}, "Si-Df-f": {"pose": "deepf", "end_to_end": False},
        "Si-Df-p": {"pose": "deepf", "end_to_end": False}, "Sp-Df-fp-end": {"pose": "deepf", "end_to_end": True}}}
    t = paper_figures.training_curve_tables(params)
    assert set(t) == {"loss_pe", "loss_e2e", "validation_pe", "validation_e2e"}
    assert t["loss_pe"].to_dict("list") == {"step": [1, 2], "Si-Df-f": [0.5, 0.4], "Si-Df-p": [0.9, 0.7]}
    assert t["validation_pe"].to_dict("list") == {"step": [2], "Si-Df-f": [0.3]}
    assert t["loss_e2e"].to_dict("list") == {"step": [1], "Sp-Df-fp-end": [2.0]}
    assert list(t["validation_e2e"].columns) == ["step"] and t["validation_e2e"].empty
