"""Relative pose of any image pair with any variant (`deepfepe estimate`).

Classical SIFT variants run at the images' own resolution. Variants with learned parts
(SuperPoint features or DeepF) run at about the pixel count they were trained at, that of
``pe.domain``'s frames (:func:`model_resolution`), with the images' own aspect ratio
(:func:`working_size`): SuperPoint is fully convolutional and DeepF works in coordinates
normalised by the image size, so neither needs the training frame's shape, and squeezing a
4:3 photograph into 128x416 would distort every structure in it. Both images are resized and
the intrinsics scaled with them (:func:`deepfepe.sequences.resize.scale_intrinsics`); the pose does not depend on the
resizing, and the printed keypoint coordinates are those of the resized images.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import cv2
import numpy as np

from deepfepe import paths
from deepfepe.features.sift import Matches, fixed_size
from deepfepe.sequences.resize import resize_image, scale_intrinsics


class EstimateError(ValueError):
    """Bad input to the estimate command (a missing checkpoint, images of different sizes, ...)."""


def model_resolution(params: Mapping[str, Any]) -> tuple[int, int]:
    """(h, w) the learned networks were trained at: pe.domain's render size, or its first train frame's."""
    dom = params["domains"][params["pe"]["domain"]]
    if dom["source"] == "render":
        h, w = dom["render"]["image_size"]
        return int(h), int(w)
    from deepfepe.sequences.kitti import load_sequence

    seq = load_sequence(paths.domain_root(params, params["pe"]["domain"]), dom["splits"]["train"][0])
    return tuple(int(v) for v in seq.image_size)  # type: ignore[return-value]


def working_size(src_hw: tuple[int, int], model_hw: tuple[int, int]) -> tuple[int, int]:
    """(h, w) with the aspect ratio of ``src_hw`` and about the pixel count of ``model_hw``
    (each side rounded, at least 16): the resolution learned variants run at."""
    s = np.sqrt(model_hw[0] * model_hw[1] / (src_hw[0] * src_hw[1]))
    return max(16, int(round(src_hw[0] * s))), max(16, int(round(src_hw[1] * s)))


def default_checkpoints(params: Mapping[str, Any], variant: str) -> dict[str, Path]:
    """The pipeline's checkpoints of a variant (its first run seed): 'superpoint' (Sp-*) and 'deepf' (*-Df-*)."""
    v = params["variants"][variant]
    seed = str(params["seeds"][0])
    out: dict[str, Path] = {}
    if v["features"] == "superpoint":
        out["superpoint"] = paths.path(params, "e2e_superpoint", variant=variant, seed=seed) if v["end_to_end"] else paths.path(params, "superpoint")
    if v["pose"] == "deepf":
        out["deepf"] = paths.deepf_model(params, variant, seed)
    return out


def weight_summary(w: np.ndarray) -> dict[str, float]:
    """DeepF's final weights (M,) summed to 1: the largest, the effective number of points
    (:func:`deepfepe.evaluate.diagnose.effective_points`, 1 / sum(w^2) here), how many exceed the
    uniform weight 1 / M, and the mass of the top 10 %."""
    from deepfepe.evaluate.diagnose import effective_points

    m = len(w)
    top = np.sort(w)[::-1][: max(1, int(np.ceil(0.1 * m)))]
    return {"max": float(w.max()), "effective_points": float(effective_points(w[None])[0]), "above_uniform": int(np.sum(w > 1.0 / m)),
            "top10_mass": float(top.sum())}


class PairEstimator:
    """A variant's relative-pose estimator for images of one size, its networks loaded once.

    Learned variants resize the images to :func:`working_size` and scale the intrinsics with them;
    classical ones run at the images' own size. Matches are cut to the variant's ``max_matches``
    best (:func:`deepfepe.features.sift.fixed_size`), as the pipeline's caches are.
    """

    def __init__(self, params: Mapping[str, Any], variant: str, src_hw: tuple[int, int], K: np.ndarray,
                 superpoint: str | Path | None = None, deepf: str | Path | None = None, K2: np.ndarray | None = None):
        """
        Args:
            src_hw: (h, w) of the images to come.
            K: (3, 3) intrinsics at ``src_hw`` (of image 1 when ``K2`` is given).
            superpoint, deepf: checkpoints overriding the pipeline's (:func:`default_checkpoints`).
        Raises:
            EstimateError: a missing checkpoint.
        """
        from deepfepe.features.correspondences import make_extractor

        self.params, self.variant = params, variant
        v = params["variants"][variant]
        self.learned = v["features"] == "superpoint" or v["pose"] == "deepf"
        self.pose = v["pose"]
        ckpt = default_checkpoints(params, variant)
        if superpoint is not None and "superpoint" in ckpt:
            ckpt["superpoint"] = Path(superpoint)
        if deepf is not None and "deepf" in ckpt:
            ckpt["deepf"] = Path(deepf)
        for role, f in ckpt.items():
            if not Path(f).is_file():
                flag = "--checkpoint" if role == "deepf" else "--superpoint"
                raise EstimateError(f"{role} checkpoint {f} of variant {variant} not found: run the pipeline "
                                    f"(snakemake -c2 reports/tables.tex) or pass {flag} PATH")
        self.checkpoints = ckpt
        self.src_hw = tuple(int(x) for x in src_hw)
        self.hw = working_size(self.src_hw, model_resolution(params)) if self.learned else self.src_hw
        self.K = scale_intrinsics(K, self.src_hw, self.hw)
        self.K2 = scale_intrinsics(K if K2 is None else K2, self.src_hw, self.hw)
        self.n_max = int(params["features"]["sift"]["max_matches"] if v["features"] == "sift" else params["fe"]["extract"]["max_matches"])
        self.extractor = make_extractor(params, v["features"], ckpt.get("superpoint"))
        self.model = None
        if self.pose == "deepf":
            from deepfepe.pose.deepf import load_deepf

            self.model, self.device = load_deepf(params, ckpt["deepf"])
        else:
            from deepfepe.pose.classical import estimator_settings

            self.est_params = estimator_settings(params["estimators"][self.pose], v["features"])

    def prepare(self, img: np.ndarray) -> np.ndarray:
        """(H, W[, 3]) uint8 image at ``src_hw`` -> the image at the working size."""
        if img.shape[:2] != self.src_hw:
            raise EstimateError(f"image of {img.shape[1]}x{img.shape[0]} pixels, expected {self.src_hw[1]}x{self.src_hw[0]}")
        return resize_image(img, self.hw)

    def detect(self, img: np.ndarray):
        """Keypoints and descriptors of an image at ``src_hw`` (coordinates at the working size)."""
        return self.extractor.detect(self.prepare(img))

    def estimate(self, k1, k2) -> dict[str, Any]:
        """The pose of two detected images: {est (PoseEstimate), matches (count), pts1, pts2 (M, 2)
        the correspondences used, weights (M,) DeepF's final weights or None, F (3, 3) or None}."""
        import torch

        from deepfepe.pose.classical import FAILED, get_estimator
        from deepfepe.pose.deepf_pose import pose_from_fundamental

        m: Matches = self.extractor.match(k1, k2)
        p1, p2, score, valid = fixed_size(m, self.n_max)
        k = int(valid.sum())
        pts1, pts2 = p1[:k], p2[:k]
        weights = F = None
        if self.model is not None:
            est = FAILED
            if k >= 8:
                t = lambda x: torch.from_numpy(np.ascontiguousarray(x[None, :k])).to(self.device)
                with torch.no_grad():
                    out = self.model(t(p1), t(p2), t(valid), torch.tensor([self.hw], dtype=torch.float32, device=self.device),
                                     score=t(score))
                F = out["F"][0, -1].double().cpu().numpy()
                weights = out["weights"][0, -1].double().cpu().numpy()
                est = pose_from_fundamental(F, pts1.astype(np.float64), pts2.astype(np.float64), self.K, self.K2)
        else:
            est = get_estimator(self.pose)(pts1, pts2, self.K, self.K2, self.est_params)
        return {"est": est, "matches": int(len(m.ratio)), "pts1": pts1, "pts2": pts2, "weights": weights, "F": F}


def estimate_pair(params: Mapping[str, Any], variant: str, img1: np.ndarray, img2: np.ndarray, K: np.ndarray,
                  superpoint: str | Path | None = None, deepf: str | Path | None = None, K2: np.ndarray | None = None) -> dict[str, Any]:
    """Relative pose of (img1, img2) with ``variant`` (X2 = R X1 + t, unit t).

    Args:
        img1, img2: (H, W) grey or (H, W, 3) RGB uint8 images of one size.
        K: (3, 3) intrinsics of both images at their own size (of image 1 when ``K2`` is given).
        K2: (3, 3) intrinsics of image 2, when its camera differs.
        superpoint, deepf: checkpoints overriding the pipeline's (:func:`default_checkpoints`).
    Returns:
        JSON-ready dict: ok, R, t, rotation angles, counts, the resolution used, DeepF weights summary;
        plus the private '_plot' entry (matches and F) for :func:`plot_estimate`.
    Raises:
        EstimateError: images of different sizes or a missing checkpoint.
    """
    import torch

    from deepfepe.geometry import rotation_angle

    if img1.shape[:2] != img2.shape[:2]:
        raise EstimateError(f"the two images differ in size: {img1.shape[1]}x{img1.shape[0]} and {img2.shape[1]}x{img2.shape[0]}")
    pe = PairEstimator(params, variant, img1.shape[:2], K, superpoint, deepf, K2)
    a, b = pe.prepare(img1), pe.prepare(img2)
    k1, k2 = pe.extractor.detect(a), pe.extractor.detect(b)
    r = pe.estimate(k1, k2)
    est, weights, F = r["est"], r["weights"], r["F"]
    # Rotation vector (axis times angle, degrees): the angle about each camera axis for small rotations.
    rvec = [float(np.degrees(x)) for x in cv2.Rodrigues(est.R)[0].ravel()] if est.ok else None
    result: dict[str, Any] = {
        "variant": variant,
        "ok": bool(est.ok),
        "R": est.R.tolist() if est.ok else None,
        "t": est.t.tolist() if est.ok else None,
        "rotation_angle_deg": float(rotation_angle(torch.as_tensor(est.R))) if est.ok else None,
        "rotation_vector_deg": rvec,
        "keypoints": [len(k1.xy), len(k2.xy)],
        "matches": r["matches"],
        "correspondences": int(len(r["pts1"])),
        "inliers": int(est.inliers),
        "resolution": {"input": list(pe.src_hw), "used": list(pe.hw), "trained": list(model_resolution(params)) if pe.learned else None,
                       "rule": "same aspect ratio as the input, about the pixel count of the training frames" if pe.learned
                       else "the input's own"},
        "intrinsics_used": [float(pe.K[0, 0]), float(pe.K[1, 1]), float(pe.K[0, 2]), float(pe.K[1, 2])],
        **({"intrinsics2_used": [float(pe.K2[0, 0]), float(pe.K2[1, 1]), float(pe.K2[0, 2]), float(pe.K2[1, 2])]} if K2 is not None else {}),
        "deepf_weights": weight_summary(weights) if weights is not None else None,
        "checkpoints": {k: str(p) for k, p in pe.checkpoints.items()},
        "convention": "X2 = R X1 + t: R, t map camera-1 coordinates to camera-2 coordinates; t has unit norm",
    }
    if est.ok and F is None:
        from deepfepe.report.figures import fundamental

        F = fundamental(est.R, est.t, pe.K, pe.K2)
    result["_plot"] = {"img1": a, "img2": b, "pts1": r["pts1"], "pts2": r["pts2"], "weights": weights, "F": F}
    return result


def plot_estimate(result: Mapping[str, Any], out: str | Path, n_lines: int = 12) -> None:
    """Matches (coloured by DeepF weight when there is one) side by side, and in image 2 the
    epipolar lines of the estimated F for the best-weighted (or first) matches."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from deepfepe.io import atomic_path
    from deepfepe.report.figures import _line_segment

    d = result["_plot"]
    a, b = d["img1"], d["img2"]
    h, w = a.shape[:2]
    grey = lambda im: im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_RGB2GRAY)
    canvas = np.concatenate([grey(a), grey(b)], 1)
    fig, ax = plt.subplots(figsize=(12, 12 * h / (2 * w) + 1.0))
    ax.imshow(canvas, cmap="gray", vmin=0, vmax=255)
    p1, p2, wts = d["pts1"], d["pts2"], d["weights"]
    colour = wts / wts.max() if wts is not None and len(wts) else np.full(len(p1), 0.6)
    for (x1, y1), (x2, y2), c in zip(p1, p2, colour):
        ax.plot([x1, x2 + w], [y1, y2], color=plt.cm.viridis(c), lw=0.6, alpha=0.4 + 0.6 * c)
    if d["F"] is not None and len(p1):
        order = np.argsort(-colour)[:n_lines]
        for i in order:
            seg = _line_segment(d["F"] @ np.array([p1[i, 0], p1[i, 1], 1.0]), w, h)
            if seg is not None:
                ax.plot(seg[0] + w, seg[1], color="orange", lw=0.8)
            ax.plot(p2[i, 0] + w, p2[i, 1], "o", color="orange", ms=3)
    title = f"{result['variant']}: {result['correspondences']} correspondences"
    if result["ok"]:
        title += f", rotation {result['rotation_angle_deg']:.2f} deg"
    ax.set_title(title)
    ax.set_axis_off()
    with atomic_path(out, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100, format="png", bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
