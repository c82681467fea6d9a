"""The real-data overlay (workflow/params/real-kitti.yaml): with KITTI and ApolloScape on disk, no
stage of the DAG reads a rendered domain; the learned models adapt, train and select their
checkpoints on KITTI."""
from __future__ import annotations

from pathlib import Path

import yaml

from deepfepe.config import load_params
from deepfepe.dvc_yaml import snakemake_jobs
from tests.conftest import REPO

RENDERED = ("synth-kitti", "synth-apollo")


def _layout(root: Path, seqs: list[str]) -> None:
    """Empty KITTI-layout placeholders: building the DAG only needs the sequence folders and pose files to exist."""
    (root / "poses").mkdir(parents=True)
    for s in seqs:
        (root / "sequences" / s / "image_2").mkdir(parents=True)
        (root / "poses" / f"{s}.txt").write_text("")


def test_real_data_run_reads_no_rendered_domain(tmp_path):
    _layout(tmp_path / "kitti", ["00", "04", "09"])
    _layout(tmp_path / "apollo", ["00"])
    roots = tmp_path / "roots.yaml"
    roots.write_text(yaml.safe_dump({"domains": {
        "kitti": {"root": str(tmp_path / "kitti"), "splits": {"train": ["00"], "val": ["04"], "test": ["09"]}},
        "apollo": {"root": str(tmp_path / "apollo")}}}))
    files = ["params.yaml", "workflow/params/real-kitti.yaml", str(roots)]
    p = load_params([REPO / f if not Path(f).is_absolute() else f for f in files])
    assert p["pe"]["domain"] == "kitti" and p["fe"]["adaptation"]["domain"] == "kitti"
    jobs = snakemake_jobs(files, REPO)
    rules = {j.rule for j in jobs}
    assert {"ha_labels", "superpoint", "pe_train", "e2e_train", "cache", "evaluate", "tables"} <= rules
    assert "render" not in rules
    for j in jobs:
        assert not set(j.wildcards.values()) & set(RENDERED), (j.rule, j.wildcards)
        for f in j.inputs + j.outputs:
            assert not any(d in f for d in RENDERED), (j.rule, f)
    ha = [j for j in jobs if j.rule == "ha_labels"]
    assert ha and all(j.wildcards["domain"] == "kitti" for j in ha)
    pe = [f for j in jobs if j.rule == "pe_train" for f in j.inputs if f.endswith(".h5")]
    assert pe and all("/kitti/" in f for f in pe)
