"""The `keypoint_figure` stage: detected keypoints of SIFT and SuperPoint on a test frame, and
MagicPoint's detections against the true corners on a synthetic-shapes test image."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from deepfepe import paths  # noqa: E402
from deepfepe.sequences.kitti import load_sequence  # noqa: E402
from deepfepe.fe_data.shapes import read_shapes_h5  # noqa: E402
from deepfepe.features.correspondences import make_extractor  # noqa: E402
from deepfepe.features.keypoints import extract_keypoints  # noqa: E402
from deepfepe.features.sift import to_gray  # noqa: E402
from deepfepe.features.superpoint import heatmap_from_logits  # noqa: E402
from deepfepe.report.figures import _save  # noqa: E402
from deepfepe.features.superpoint import load_superpoint  # noqa: E402
from deepfepe.features.keypoints import detection_scores  # noqa: E402


def magicpoint_detections(model_path: str | Path, image: np.ndarray, params: Mapping[str, Any]) -> np.ndarray:
    """MagicPoint keypoints (K, 2) (x, y) of one (H, W) uint8 grey image with ``fe.magicpoint`` settings."""
    mp = params["fe"]["magicpoint"]
    model = load_superpoint(model_path, float(params["fe"]["width"]), str(params["fe"]["precision"]))
    x = torch.from_numpy(image.astype(np.float32) / 255.0)[None, None]
    with torch.no_grad():
        heat = heatmap_from_logits(model(x.to(next(model.parameters()).device))["logits"])
    kp, _ = extract_keypoints(heat, mp["nms_radius"], mp["threshold"], mp["border"], mp["top_k"])
    return kp[0].cpu().numpy()


def pick_shapes_image(keypoints: list[np.ndarray], labels: np.ndarray, primitive_names: list[str]) -> int:
    """Index of the test image shown: the first with the most true corners among the first of each primitive."""
    firsts = [int(np.flatnonzero(labels == k)[0]) for k in range(len(primitive_names)) if (labels == k).any()]
    return max(firsts, key=lambda i: (len(keypoints[i]), -i))


def keypoints_figure(params: Mapping[str, Any], superpoint: str | Path, magicpoint: str | Path, shapes_test: str | Path,
                     out: str | Path) -> dict[str, Any]:
    """Three panels: SIFT and SuperPoint keypoints on the middle frame of the first test sequence of the
    source domain (``report.source_domain``), MagicPoint detections (with the true corners) on a shapes
    test image. Returns what was shown (frame, counts, MagicPoint precision / recall on that image)."""
    domain = params["report"]["source_domain"]
    seq_id = params["domains"][domain]["splits"]["test"][0]
    seq = load_sequence(paths.domain_root(params, domain), seq_id, check_images=False)
    frame = len(seq) // 2
    rgb = seq.image(frame)
    sift = make_extractor(params, "sift").detect(rgb)
    sp = make_extractor(params, "superpoint", model=superpoint).detect(rgb)

    images, kps, labels, names = _read_shapes(shapes_test)
    i = pick_shapes_image(kps, labels, names)
    det = magicpoint_detections(magicpoint, images[i], params)
    tp, n_pred, n_true = detection_scores(det, kps[i], float(params["fe"]["magicpoint"]["match_px"]))

    fig = plt.figure(figsize=(10, 6.2), constrained_layout=True)
    grid = fig.add_gridspec(2, 2, width_ratios=[2.6, 1.0])
    grey = to_gray(rgb)
    for row, (name, xy, colour) in enumerate((("SIFT", sift.xy, "tab:orange"), ("SuperPoint", sp.xy, "tab:green"))):
        ax = fig.add_subplot(grid[row, 0])
        ax.imshow(grey, cmap="gray", vmin=0, vmax=255)
        ax.scatter(xy[:, 0], xy[:, 1], s=4, c=colour, linewidths=0)
        ax.set_title(f"{name}: {len(xy)} keypoints, {domain} {seq_id} frame {frame}", fontsize=9)
        ax.set_axis_off()
    ax = fig.add_subplot(grid[:, 1])
    ax.imshow(images[i], cmap="gray", vmin=0, vmax=255)
    if len(kps[i]):
        ax.scatter(kps[i][:, 0], kps[i][:, 1], s=36, facecolors="none", edgecolors="tab:blue", label="true corners")
    if len(det):
        ax.scatter(det[:, 0], det[:, 1], s=10, c="tab:red", linewidths=0, label="MagicPoint")
    ax.legend(loc="lower center", fontsize=7, bbox_to_anchor=(0.5, -0.25))
    ax.set_title(f"MagicPoint on shapes ({names[labels[i]]}):\n{tp} of {n_true} corners found, {n_pred} detections", fontsize=9)
    ax.set_axis_off()
    _save(fig, out)
    return {"domain": domain, "seq": seq_id, "frame": frame, "sift": int(len(sift.xy)), "superpoint": int(len(sp.xy)),
            "shapes_index": i, "primitive": names[labels[i]], "magicpoint_detections": n_pred, "true_corners": n_true,
            "corners_found": tp}


def _read_shapes(path: str | Path) -> tuple[np.ndarray, list[np.ndarray], np.ndarray, list[str]]:
    from deepfepe.fe_data.primitives import PRIMITIVES

    images, kps, labels = read_shapes_h5(path)[:3]
    return images, kps, np.asarray(labels), list(PRIMITIVES)
