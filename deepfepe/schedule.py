"""Job priorities for Snakemake's scheduler: the longest chain of the pipeline goes first.

Among the jobs whose inputs are ready, Snakemake starts the highest ``priority:`` first and breaks
ties by input size, which favours the large SIFT caches and their evaluations. The wall time of a
run on few cores is bounded below by its longest chain of dependent jobs:

    shapes -> magicpoint -> (renders of the labelled sequences) -> ha_labels -> superpoint
    -> SuperPoint caches of pe.domain's train / val -> DeepF trainings, each from its `init`
    -> end-to-end training -> its test caches -> diagnose -> summary / tables

so a job on that chain is started before any job off it, and among the trainings the one with
the most trainings waiting on it goes first (Sp-Df-f before Sp-Df-p: Sp-Df-fp, then Sp-Df-fp-end
and its caches wait on it). Measured on the default profile at 66b83a3 (priorities by rule only):
the labels of the train split waited 53 s for a render that SIFT jobs had pushed back, and
Sp-Df-f started 215 s after its caches were ready, behind Sp-Df-p and Si-Df-fp. With the renders
of the labelled sequences at the priority of MagicPoint, they went first and MagicPoint started
after 74 s instead of 20: the renders are needed only once MagicPoint is trained, so they rank
just below it.

At the end of a run the diagnoses are the long jobs (an end-to-end variant's runs RANSAC over
the test split, about 2 min), and each waits on the test caches of its domain, the RANSAC
evaluation whose inlier sets it reads and, for an end-to-end variant, its own test cache. Ranked
with the other evaluations, those waited behind them: in the run from clean at c4b2649 the
Sp-Ran evaluation started 3.5 min after its cache, `Sp-Df-fp-end`'s diagnosis then ran alone on
one core for the last 70 s, and the test caches the end-to-end caches copy from waited for every
training. So the diagnoses' inputs rank just below the trainings, and the diagnoses above the
other end-to-end caches, whose only followers are short evaluations.

Priorities change only the order of jobs, never their outputs.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any, Mapping

from deepfepe.config import sequences
from deepfepe.paths import diagnosed_variants, features_of, ransac_baseline, uses_superpoint

FE_HEAD = 65  # the synthetic shapes and MagicPoint: the chain's first 7-8 minutes
FE_CHAIN = 60  # homography adaptation, SuperPoint, and the renders the labels wait for
FE_CACHE = 55  # the SuperPoint caches DeepF trains and validates on
TRAINING = 40  # a training with nothing downstream but evaluation; + STEP per job waiting on it
STEP = 5
DIAGNOSE_INPUT = 32  # what a diagnosis waits on: its domain's test caches, its RANSAC evaluation, its own test cache
DIAGNOSE = 31  # the longest job after the caches (a RANSAC pass over the test split)
E2E_CACHE = 30  # an end-to-end variant's test caches
OTHER_CACHE = 20
DEFAULT = 0


def downstream_depth(params: Mapping[str, Any], variant: str) -> int:
    """The number of heavy jobs (trainings, and an end-to-end variant's test-cache extraction)
    that wait on ``variant``'s training, along its longest chain: 0 for a variant nothing starts
    from, e.g. Sp-Df-f -> Sp-Df-fp -> Sp-Df-fp-end -> its caches is 3."""
    variants = params["variants"]
    if variant not in variants:
        raise KeyError(f"no variant {variant!r} in params.yaml `variants`")

    @lru_cache(maxsize=None)
    def depth(v: str) -> int:
        own = 1 if variants[v]["end_to_end"] else 0  # its test caches are extracted after it
        children = [c for c, d in variants.items() if d["init"] == v]
        return max([own] + [1 + depth(c) for c in children])

    return depth(variant)


def labelled_sequences(params: Mapping[str, Any]) -> set[tuple[str, str]]:
    """(domain, sequence) of every frame sequence homography adaptation labels (SuperPoint trains on them)."""
    ad = params["fe"]["adaptation"]
    return {(ad["domain"], s) for split in ad["splits"] for s in sequences(params, ad["domain"], split)}


def feeds_a_diagnosis(params: Mapping[str, Any], rule: str, wildcards: Mapping[str, str]) -> bool:
    """Whether a cache, end-to-end cache or evaluation job is an input of a diagnose job: the test
    caches of the diagnosed variants' features on the diagnosed domain (report.source_domain),
    which their RANSAC baselines are evaluated on, the evaluations there of those baselines, and
    the diagnosed end-to-end variants' own test caches."""
    if wildcards.get("domain") != params["report"]["source_domain"]:
        return False
    diagnosed = diagnosed_variants(params)
    if rule == "cache":
        return wildcards["split"] == "test" and wildcards["features"] in {features_of(params, v) for v in diagnosed}
    if rule == "e2e_cache":
        return wildcards["split"] == "test" and wildcards["variant"] in diagnosed
    if rule == "evaluate":
        return wildcards["variant"] in {ransac_baseline(params, v) for v in diagnosed}
    return False


def priority(params: Mapping[str, Any], rule: str, wildcards: Mapping[str, str]) -> int:
    """Snakemake ``priority:`` of a job of ``rule`` with these wildcards (higher starts first)."""
    if rule in ("shapes", "magicpoint"):
        return FE_HEAD
    if rule in ("ha_labels", "superpoint"):
        return FE_CHAIN
    if rule == "render":
        labelled = uses_superpoint(params) and (wildcards["domain"], wildcards["seq"]) in labelled_sequences(params)
        return FE_CHAIN if labelled else DEFAULT
    if rule == "cache":
        pe_split = wildcards["domain"] == params["pe"]["domain"] and wildcards["split"] in ("train", "val")
        if wildcards["features"] == "superpoint" and pe_split:
            return FE_CACHE
        return DIAGNOSE_INPUT if feeds_a_diagnosis(params, rule, wildcards) else OTHER_CACHE
    if rule in ("pe_train", "e2e_train"):
        return TRAINING + STEP * downstream_depth(params, wildcards["variant"])
    if rule == "e2e_cache":
        return DIAGNOSE_INPUT if feeds_a_diagnosis(params, rule, wildcards) else E2E_CACHE
    if rule == "evaluate":
        return DIAGNOSE_INPUT if feeds_a_diagnosis(params, rule, wildcards) else DEFAULT
    if rule == "diagnose":
        return DIAGNOSE
    return DEFAULT
