"""The feature-extraction chain inside the ci-profile pipeline run (the session's `ci_run`):
shapes -> MagicPoint -> homography-adaptation labels -> SuperPoint -> SuperPoint correspondences.

Checks the stages, their files and MLflow runs, and that the trained SuperPoint matches a
homography-warped frame far better than an untrained network.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytestmark = pytest.mark.slow
TARGET = "data/ci/cache/superpoint/synth-kitti/test.h5"
# Matching accuracy under random homographies (3 px) that the ci-profile SuperPoint must reach and
# an untrained network must not. Measured: ci-trained 0.31, untrained (seed 0) 0.16; the default
# profile's longer training reaches about 0.4 (the README's table).
MIN_ACCURACY = 0.25


@pytest.fixture(scope="module")
def fe_run(ci_run):
    return ci_run


def test_shapes_cover_every_primitive(fe_run):
    from deepfepe.fe_data.primitives import PRIMITIVES
    from deepfepe.fe_data.shapes import read_shapes_h5

    images, kps, labels, attrs = read_shapes_h5(fe_run / "data/ci/fe/shapes/train.h5")
    assert sorted(set(labels.tolist())) == list(range(len(PRIMITIVES)))
    assert len(images) == 12 * len(PRIMITIVES) and images.dtype == np.uint8


def test_training_stages_write_checkpoints_and_metrics(fe_run, ci_params):
    import torch

    from deepfepe.features.superpoint import SuperPoint
    from deepfepe.checkpoint_files import load_checkpoint

    for stage, key in (("magicpoint", "f1"), ("superpoint", "matching_accuracy")):
        steps = ci_params["fe"][stage]["iterations"]
        m = json.loads((fe_run / f"data/ci/fe/{stage}/metrics.json").read_text())
        assert m["steps"] == steps and m["skipped_steps"] == 0 and math.isfinite(m["best"][key])
        net = SuperPoint(width=0.25)
        load_checkpoint(fe_run / f"data/ci/fe/{stage}/best.pt", net)
        assert all(torch.isfinite(p).all() for p in net.parameters())
        assert (fe_run / f"data/ci/fe/{stage}/last.pt").is_file()


def test_pseudo_labels_cover_every_training_frame(fe_run):
    import h5py

    with h5py.File(fe_run / "data/ci/fe/labels/synth-kitti/train.h5", "r") as f:
        assert len(f["frame"]) == 2 * 10  # every 2nd frame (fe.adaptation.frame_step) of two ci train sequences of 20
        off = f["offsets"][:]
        assert off[0] == 0 and (np.diff(off) >= 0).all() and off[-1] == len(f["keypoints"])


def test_superpoint_cache_has_the_foundation_format(fe_run):
    from deepfepe.features.cache import CorrespondenceCache

    with CorrespondenceCache(fe_run / TARGET) as c:
        d = c.read()
        assert c.attrs["features"] == "superpoint" and len(c) == 2 * 69
    assert d["valid"].sum(1).mean() > 20
    v = d["valid"]
    assert (d["pts1"][v] >= 0).all() and (d["pts1"][v][:, 0] <= 415).all() and (d["pts1"][v][:, 1] <= 127).all()


def test_training_runs_log_per_step_metrics(fe_run, ci_params):
    from mlflow.tracking import MlflowClient

    c = MlflowClient(f"sqlite:///{fe_run / 'mlflow.db'}")
    exp = c.get_experiment_by_name("deepfepe")
    runs = {s: c.search_runs([exp.experiment_id], f"tags.stage = '{s}'")[0] for s in ("magicpoint", "superpoint")}
    assert set(runs) == {"magicpoint", "superpoint"}
    mp, sp = ci_params["fe"]["magicpoint"], ci_params["fe"]["superpoint"]
    assert len(c.get_metric_history(runs["magicpoint"].info.run_id, "loss")) == mp["iterations"]
    assert len(c.get_metric_history(runs["superpoint"].info.run_id, "val_matching_accuracy")) == -(-sp["iterations"] // sp["val_every"])
    assert {a.path for a in c.list_artifacts(runs["superpoint"].info.run_id)} >= {"checkpoints", "metrics.json"}


def _homography_check(model, params):
    """Matching accuracy (fraction of mutual-NN matches within match_px of the true position) and
    matches per frame, on source-domain test frames each warped by a random homography."""
    from deepfepe import paths
    from deepfepe.sequences.kitti import load_sequence
    from deepfepe.features.sift import to_gray
    from deepfepe.train.fe_stages import trainer_config
    from deepfepe.train.superpoint import validate

    import torch

    seq = load_sequence(paths.domain_root(params, "synth-kitti"), "09", check_images=False)
    frames = np.stack([to_gray(seq.image(i)) for i in range(0, len(seq), 7)])
    return validate(model, frames, trainer_config(params, "superpoint"), torch.device("cpu"))


def test_trained_superpoint_matches_a_warped_test_frame_and_an_untrained_one_does_not(fe_run, ci_params, monkeypatch):
    import torch

    from deepfepe.features.superpoint import SuperPoint
    from deepfepe.features.superpoint import load_superpoint

    monkeypatch.chdir(fe_run)  # the rendered test frames of the run
    trained = _homography_check(load_superpoint(fe_run / "data/ci/fe/superpoint/best.pt", ci_params["fe"]["width"]).cpu(), ci_params)
    torch.manual_seed(0)
    untrained = _homography_check(SuperPoint(width=ci_params["fe"]["width"]).eval(), ci_params)
    assert trained["matches"] >= 20, trained
    assert trained["matching_accuracy"] >= MIN_ACCURACY, (trained, untrained)
    assert untrained["matching_accuracy"] < MIN_ACCURACY, (trained, untrained)
