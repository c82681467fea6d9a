"""The `cache` stage: match consecutive frames (and stereo pairs) of a split and store them in the HDF5 cache."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from deepfepe.errors import KittiLayoutError
from deepfepe.features.cache import CacheWriter, PairRecord
from deepfepe.sequences.kitti import load_sequence, stereo_frames
from deepfepe.sequences.kitti_poses import relative_poses
from deepfepe.features.sift import Sift, fixed_size
from deepfepe.paths import cache_frame_step, domain_root
from deepfepe.progress import progress_bar

FEATURES = ("sift", "superpoint")


def feature_params(params: Mapping[str, Any], features: str) -> dict[str, Any]:
    """The parameters an extractor reads: ``features.sift``, or ``fe.extract`` (+ width and precision) for SuperPoint."""
    if features == "sift":
        return dict(params["features"]["sift"])
    if features == "superpoint":
        return {**params["fe"]["extract"], "width": params["fe"]["width"], "precision": params["fe"]["precision"]}
    raise ValueError(f"unknown features {features!r}; available: {FEATURES}")


def make_extractor(params: Mapping[str, Any], features: str, model: str | Path | None = None):
    """The feature extractor/matcher named by a variant's ``features`` (SuperPoint needs ``model``)."""
    fp = feature_params(params, features)
    if features == "sift":
        return Sift(fp)
    if model is None:
        raise ValueError("superpoint features need a trained model checkpoint (--model)")
    from deepfepe.features.matching import SuperPointExtractor
    from deepfepe.features.superpoint import load_superpoint

    net = load_superpoint(model, float(fp["width"]), str(fp["precision"]))
    return SuperPointExtractor(net, {**fp, "device": str(next(net.parameters()).device)})


def build_cache(params: Mapping[str, Any], features: str, domain: str, split: str, out: str | Path, progress: bool = True,
                model: str | Path | None = None, with_stereo: bool = True, all_stereo: bool = False) -> Path:
    """Extract and match features on every consecutive frame pair of a split, and on its stereo
    pairs (``domains.<domain>.stereo``: the left and right camera of one frame; ``with_stereo=False``
    leaves them out, for a cache no phase draws them from). The stereo pairs are every
    ``cache_frame_step.<features>``-th frame's (0: none), or with ``all_stereo`` every
    ``frame_step``-th frame's (all that have one: the end-to-end adaptations' train caches).

    Each left frame is described once and reused for the pair before and after it and for its
    stereo pair. A sequence's stereo pairs follow its consecutive pairs; they have ``frame1 ==
    frame2``, ``R = I`` and ``t`` the offset of the right camera (:attr:`KittiSequence.stereo_t`).

    Returns:
        The written cache file ``out``.
    Raises:
        KittiLayoutError: a stereo frame without its right image (the message names the file).
    """
    dom = params["domains"][domain]
    seqs = [load_sequence(domain_root(params, domain), s) for s in dom["splits"][split]]
    stereo_settings = dom.get("stereo") if with_stereo else None
    step = None if all_stereo or stereo_settings is None else cache_frame_step(stereo_settings, features)
    stereo = {s.seq: stereo_frames(stereo_settings, split, len(s), step) for s in seqs}
    for s in seqs:
        missing = [s.right_image_path(i) for i in stereo[s.seq] if not s.right_image_path(i).is_file()]
        if missing:
            raise KittiLayoutError(f"domains.{domain}.stereo asks for the stereo pairs of split {split}: {len(missing)} right "
                                   f"image(s) of sequence {s.seq} missing, the first {missing[0]}")
    n_pairs = sum(max(0, len(s) - 1) + len(stereo[s.seq]) for s in seqs)
    fparams = feature_params(params, features)
    n_max = int(fparams["max_matches"])
    extractor = make_extractor(params, features, model)
    attrs = {"features": features, "feature_params": dict(fparams), "domain": domain, "split": split}
    with CacheWriter(out, n_pairs, n_max, attrs) as w:
        bar = progress_bar(n_pairs, f"cache {features}/{domain}/{split}", enabled=progress)
        for s in seqs:
            R, t = relative_poses(s.poses)
            prev = extractor.detect(s.image(0)) if len(s) else None
            h, wd = s.image_size
            wanted = set(stereo[s.seq])
            left = {0: prev} if 0 in wanted else {}
            for i in range(len(s) - 1):
                cur = extractor.detect(s.image(i + 1))
                m = extractor.match(prev, cur)
                p1, p2, score, valid = fixed_size(m, n_max)
                w.add(PairRecord(p1, p2, score, valid, len(m.ratio), s.K, s.K, R[i], t[i], s.seq, i, i + 1, (h, wd)))
                prev = cur
                if i + 1 in wanted:
                    left[i + 1] = cur
                bar.update(1)
            for i in stereo[s.seq]:
                m = extractor.match(left[i], extractor.detect(s.right_image(i)))
                p1, p2, score, valid = fixed_size(m, n_max)
                w.add(PairRecord(p1, p2, score, valid, len(m.ratio), s.K, s.K_right, np.eye(3), s.stereo_t, s.seq, i, i, (h, wd)))
                bar.update(1)
        bar.close()
    return Path(out)


def same_superpoint(a: str | Path, b: str | Path, width: float) -> bool:
    """Whether two SuperPoint checkpoints hold bit-identical weights and BatchNorm statistics."""
    import torch

    from deepfepe.features.superpoint import load_superpoint

    sa, sb = load_superpoint(a, width).state_dict(), load_superpoint(b, width).state_dict()
    return sa.keys() == sb.keys() and all(sa[k].dtype == sb[k].dtype and torch.equal(sa[k], sb[k]) for k in sa)


def cache_mismatch(params: Mapping[str, Any], path: str | Path, features: str, domain: str, split: str) -> str | None:
    """None when the cache at ``path`` was written for these features, domain and split with the
    current extraction settings (``feature_params``); otherwise what differs, for an error message."""
    from deepfepe.features.cache import CorrespondenceCache

    want = json.loads(json.dumps(dict(feature_params(params, features))))
    with CorrespondenceCache(path) as c:
        a = c.attrs
    stored = json.loads(a["feature_params"]) if isinstance(a.get("feature_params"), str) else None
    got = {"features": str(a.get("features")), "domain": str(a.get("domain")), "split": str(a.get("split"))}
    expected = {"features": features, "domain": domain, "split": split}
    wrong = [f"{k} {got[k]!r} (expected {expected[k]!r})" for k in expected if got[k] != expected[k]]
    if stored != want:
        wrong.append("extraction settings that differ from the current parameters")
    return "; ".join(wrong) or None


def reuse_cache(params: Mapping[str, Any], domain: str, split: str, model: str | Path, base_cache: str | Path,
                base_model: str | Path, out: str | Path) -> bool:
    """Copy ``base_cache`` to ``out`` instead of extracting again, when that gives the same file.

    An end-to-end run whose fine-tuning only made validation worse publishes its starting point, so
    its SuperPoint ``model`` is the ``superpoint`` stage's ``base_model`` and its cache would equal
    the base cache built from it (same frames, same ``fe.extract`` settings, deterministic
    extraction). Copies (atomically) and returns True only when the weights are bit-identical and
    the base cache was written for this domain, split and these extraction settings; returns False
    and leaves ``out`` alone otherwise.
    """
    from deepfepe.io import copy_file

    fp = feature_params(params, "superpoint")
    if not same_superpoint(model, base_model, float(fp["width"])):
        return False
    if cache_mismatch(params, base_cache, "superpoint", domain, split):
        return False
    copy_file(base_cache, out)
    return True
