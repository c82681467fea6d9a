"""The feature-extraction chain on the `ci` profile: shapes -> MagicPoint -> homography-adaptation
labels -> SuperPoint -> SuperPoint correspondence cache, run by Snakemake in a temporary copy.

This checks the stages, their files and their MLflow runs; it does not judge how well the tiny
ci-profile networks learn.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tests.test_pipeline import _copy_project, _snakemake

pytestmark = pytest.mark.slow
TARGET = "data/ci/cache/superpoint/synth-kitti/test.h5"


@pytest.fixture(scope="module")
def fe_run(tmp_path_factory):
    work = _copy_project(tmp_path_factory.mktemp("fe"))
    r = _snakemake(work, TARGET, "--configfile", "workflow/params/ci.yaml")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-5000:]
    return work


def test_shapes_cover_every_primitive(fe_run):
    from deepfepe.data.shapes import PRIMITIVES, read_shapes_h5

    images, kps, labels, attrs = read_shapes_h5(fe_run / "data/ci/fe/shapes/train.h5")
    assert sorted(set(labels.tolist())) == list(range(len(PRIMITIVES)))
    assert len(images) == 12 * len(PRIMITIVES) and images.dtype == np.uint8


def test_training_stages_write_checkpoints_and_metrics(fe_run):
    import torch

    from deepfepe.features.superpoint import SuperPoint
    from deepfepe.train.checkpoint import load_checkpoint

    for stage, steps, key in (("magicpoint", 30, "f1"), ("superpoint", 12, "matching_accuracy")):
        m = json.loads((fe_run / f"data/ci/fe/{stage}/metrics.json").read_text())
        assert m["steps"] == steps and m["skipped_steps"] == 0 and math.isfinite(m["best"][key])
        net = SuperPoint(width=0.25)
        load_checkpoint(fe_run / f"data/ci/fe/{stage}/best.pt", net)
        assert all(torch.isfinite(p).all() for p in net.parameters())
        assert (fe_run / f"data/ci/fe/{stage}/last.pt").is_file()


def test_pseudo_labels_cover_every_training_frame(fe_run):
    import h5py

    with h5py.File(fe_run / "data/ci/fe/labels/synth-kitti/train.h5", "r") as f:
        assert len(f["frame"]) == 2 * 20  # two ci train sequences of 20 frames
        off = f["offsets"][:]
        assert off[0] == 0 and (np.diff(off) >= 0).all() and off[-1] == len(f["keypoints"])


def test_superpoint_cache_has_the_foundation_format(fe_run):
    from deepfepe.data.cache import CorrespondenceCache

    with CorrespondenceCache(fe_run / TARGET) as c:
        d = c.read()
        assert c.attrs["features"] == "superpoint" and len(c) == 2 * 69
    assert d["valid"].sum(1).mean() > 20
    v = d["valid"]
    assert (d["pts1"][v] >= 0).all() and (d["pts1"][v][:, 0] <= 415).all() and (d["pts1"][v][:, 1] <= 127).all()


def test_training_runs_log_per_step_metrics(fe_run):
    from mlflow.tracking import MlflowClient

    c = MlflowClient(f"sqlite:///{fe_run / 'mlflow.db'}")
    exp = c.get_experiment_by_name("deepfepe")
    runs = {s: c.search_runs([exp.experiment_id], f"tags.stage = '{s}'")[0] for s in ("magicpoint", "superpoint")}
    assert set(runs) == {"magicpoint", "superpoint"}
    assert len(c.get_metric_history(runs["magicpoint"].info.run_id, "loss")) == 30
    assert len(c.get_metric_history(runs["superpoint"].info.run_id, "val_matching_accuracy")) == 2
    assert {a.path for a in c.list_artifacts(runs["superpoint"].info.run_id)} >= {"checkpoints", "metrics.json"}
