"""deepfepe.schedule: the jobs of the longest chain get the highest Snakemake priorities."""
from __future__ import annotations

import re
import subprocess
import sys

import pytest

from deepfepe.schedule import downstream_depth, priority


def test_downstream_depth_counts_the_longest_chain_of_jobs_waiting_on_a_training(default_params):
    depth = {v: downstream_depth(default_params, v) for v in default_params["variants"]}
    # Sp-Df-f -> Sp-Df-fp -> Sp-Df-fp-end -> its test caches; Sp-Df-f-end is a shorter branch.
    assert depth["Sp-Df-f"] == 3
    assert depth["Sp-Df-fp"] == 2 and depth["Sp-Df-p"] == 2  # -> *-end -> caches
    assert depth["Si-Df-f"] == 1  # -> Si-Df-fp
    assert depth["Sp-Df-fp-end"] == 1  # its own test caches
    assert depth["Si-Df-p"] == depth["Si-Df-fp"] == 0


def test_a_longer_init_chain_raises_the_depth_of_its_root(default_params):
    v = default_params["variants"]
    v["Si-Df-fpp"] = {**v["Si-Df-fp"], "init": "Si-Df-fp"}
    assert downstream_depth(default_params, "Si-Df-fpp") == 0
    assert downstream_depth(default_params, "Si-Df-fp") == 1
    assert downstream_depth(default_params, "Si-Df-f") == 2
    with pytest.raises(KeyError, match="no variant 'Nope'"):
        downstream_depth(default_params, "Nope")


def test_chain_jobs_outrank_the_jobs_beside_them(default_params):
    p = lambda rule, **w: priority(default_params, rule, w)
    train = lambda v: p("pe_train", variant=v, seed="0")
    # SuperPoint's labels wait for the renders of the labelled sequences, not for the test ones.
    assert p("render", domain="synth-kitti", seq="00") > p("render", domain="synth-kitti", seq="09")
    assert p("shapes", split="train") == p("magicpoint") > p("render", domain="synth-kitti", seq="04") > p("render", domain="synth-apollo", seq="00")
    assert p("render", domain="synth-kitti", seq="04") == p("ha_labels", domain="synth-kitti", split="train")
    # The SuperPoint caches DeepF trains on go before the SIFT ones and the test caches.
    assert p("cache", features="superpoint", domain="synth-kitti", split="train") > p("cache", features="sift", domain="synth-kitti", split="train")
    assert p("cache", features="superpoint", domain="synth-kitti", split="val") > p("cache", features="superpoint", domain="synth-kitti", split="test")
    # Among the trainings ready together after those caches, Sp-Df-f (the longest chain) first.
    assert train("Sp-Df-f") > train("Sp-Df-p") > train("Si-Df-p")
    assert train("Sp-Df-fp") > p("e2e_train", variant="Sp-Df-fp-end", seed="0") > train("Si-Df-fp")
    assert p("diagnose", variant="Sp-Df-fp-end", domain="synth-kitti", seed="0") > p("evaluate", variant="Si-MAGSAC", domain="synth-kitti", seed="0")


def test_what_the_diagnoses_wait_on_goes_first_at_the_end(default_params):
    """The diagnoses' inputs (their domain's test caches, the RANSAC evaluations whose inlier sets
    they read, the diagnosed end-to-end variant's test cache) and then the diagnoses outrank the
    other end-to-end caches and evaluations, and stay below every training."""
    p = lambda rule, **w: priority(default_params, rule, w)
    src, tgt = "synth-kitti", "synth-apollo"
    assert default_params["report"]["source_domain"] == src
    inputs = [p("cache", features="superpoint", domain=src, split="test"), p("cache", features="sift", domain=src, split="test"),
              p("evaluate", variant="Sp-Ran", domain=src, seed="0"), p("evaluate", variant="Si-Ran", domain=src, seed="0"),
              p("e2e_cache", variant="Sp-Df-fp-end", domain=src, split="test", seed="0")]
    others = [p("e2e_cache", variant="Sp-Df-f-end", domain=src, split="test", seed="0"),
              p("e2e_cache", variant="Sp-Df-fp-end", domain=tgt, split="test", seed="0"),
              p("cache", features="superpoint", domain=tgt, split="test"),
              p("evaluate", variant="Sp-Ran", domain=tgt, seed="0"), p("evaluate", variant="Si-MAGSAC", domain=src, seed="0"),
              p("evaluate", variant="Sp-Df-fp-end", domain=src, seed="0")]
    diagnose = p("diagnose", variant="Sp-Df-fp-end", domain=src, seed="0")
    lowest_training = min(p("pe_train", variant=v, seed="0") for v in default_params["variants"] if default_params["variants"][v]["pose"] == "deepf")
    assert lowest_training > min(inputs) and max(inputs) > diagnose > max(others)
    # Without Sp-Df-fp-end among the diagnosed, its test cache ranks with the other end-to-end ones.
    default_params["evaluation"]["diagnose"]["variants"] = ["Si-Df-fp"]
    assert p("e2e_cache", variant="Sp-Df-fp-end", domain=src, split="test", seed="0") == others[0]
    assert p("evaluate", variant="Sp-Ran", domain=src, seed="0") == 0 < p("evaluate", variant="Si-Ran", domain=src, seed="0")


def test_without_superpoint_variants_no_render_is_raised(default_params):
    default_params["variants"] = {k: v for k, v in default_params["variants"].items() if v["features"] == "sift"}
    assert priority(default_params, "render", {"domain": "synth-kitti", "seq": "00"}) == 0


def test_snakemake_gives_the_jobs_these_priorities(tmp_path):
    """The rules pass each job's wildcards to deepfepe.schedule (read back from a dry run)."""
    from tests.pipeline import copy_project, env

    work = copy_project(tmp_path / "work")
    r = subprocess.run([sys.executable, "-m", "snakemake", "-n", "-c2", "reports/tables.tex"],
                       cwd=work, env=env(), capture_output=True, text=True, timeout=300)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:]
    jobs = {}
    for block in re.split(r"\n(?=(?:local)?rule \w+:)", out):
        m = re.match(r"(?:local)?rule (\w+):", block)
        wc = re.search(r"wildcards: (.*)", block)
        pr = re.search(r"priority: (\d+)", block)
        if m:
            jobs[(m.group(1), wc.group(1) if wc else "")] = int(pr.group(1)) if pr else 0
    assert jobs[("pe_train", "variant=Sp-Df-f, seed=0")] == 55
    assert jobs[("pe_train", "variant=Si-Df-p, seed=0")] == 40
    assert jobs[("render", "domain=synth-kitti, seq=00")] == 60
    assert jobs[("render", "domain=synth-kitti, seq=09")] == 0
    assert jobs[("magicpoint", "")] == 65
    assert jobs[("evaluate", "variant=Sp-Ran, domain=synth-kitti, seed=0")] == 32
    assert jobs[("evaluate", "variant=Sp-Ran, domain=synth-apollo, seed=0")] == 0
    assert jobs[("diagnose", "variant=Sp-Df-fp-end, domain=synth-kitti, seed=0")] == 31
