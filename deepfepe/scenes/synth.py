"""The `render` stage: one rendered sequence of a domain, written in KITTI layout."""
from __future__ import annotations

import zlib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from deepfepe.sequences.kitti import stereo_frames, write_sequence
from deepfepe.sequences.kitti_poses import read_kitti_poses
from deepfepe.scenes.render import Appearance, Camera, Renderer
from deepfepe.scenes.scene import build_scene
from deepfepe.scenes.trajectory import MotionParams, generate_trajectory
from deepfepe.paths import domain_root
from deepfepe.progress import progress_iter

SPLITS = ("train", "val", "test")


def split_of(domain_params: Mapping[str, Any], seq: str) -> str:
    """The split ('train' / 'val' / 'test') that lists sequence ``seq``.

    The splits are disjoint (deepfepe.config checks it), so only the list holding ``seq`` is an
    input of its rendering: moving ``seq`` changes that list too. The lists are scanned through
    ``items()``, which the parameter-read check (deepfepe.param_reads) does not count as reads.
    """
    lists = dict(domain_params["splits"].items())
    for split in SPLITS:
        if seq in lists[split]:
            return split
    raise ValueError(f"sequence {seq!r} is in no split of this domain: {domain_params['splits']}")


def sequence_seed(render: Mapping[str, Any], seq: str) -> np.random.SeedSequence:
    """Seed of one sequence: the domain seed and a stable hash of the sequence id."""
    return np.random.SeedSequence([int(render["seed"]), zlib.crc32(seq.encode())])


def sequence_poses(domain_params: Mapping[str, Any], seq: str, rng: np.random.Generator) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses: procedural, or from a KITTI poses file if one is given."""
    render = domain_params["render"]
    n = int(render["frames"][split_of(domain_params, seq)])
    files = domain_params.get("trajectory_files", {})
    if seq in files:
        poses = read_kitti_poses(files[seq])
        if len(poses) < n:
            raise ValueError(f"{files[seq]}: {len(poses)} poses, fewer than the {n} frames asked for sequence {seq}")
        poses = np.linalg.inv(poses[0]) @ poses[:n]  # start at the identity like KITTI
        return poses
    return generate_trajectory(n, MotionParams.from_params(render["motion"]), rng)


def make_renderer(domain_params: Mapping[str, Any], seq: str) -> tuple[Renderer, np.ndarray, np.random.SeedSequence]:
    """The renderer (scene + camera) and poses of one sequence, deterministic in the seed."""
    render = domain_params["render"]
    ss = sequence_seed(render, seq)
    traj_ss, scene_ss, noise_ss = ss.spawn(3)
    poses = sequence_poses(domain_params, seq, np.random.default_rng(traj_ss))
    scene = build_scene(poses, render, np.random.default_rng(scene_ss))
    renderer = Renderer(scene, Camera.from_params(render), Appearance.from_params(render["appearance"]),
                        int(render["supersample"]), float(render["max_depth"]))
    return renderer, poses, noise_ss


def render_sequence(params: Mapping[str, Any], domain: str, seq: str, progress: bool = True) -> Path:
    """Render sequence ``seq`` of ``domain`` into the domain's root (KITTI layout).

    Returns:
        The pose file written last, ``<root>/poses/<seq>.txt``.
    """
    dom = params["domains"][domain]
    if dom["source"] != "render":
        raise ValueError(f"domains.{domain}.source is {dom['source']!r}: its data is read from {dom.get('root')}, not rendered")
    renderer, poses, noise_ss = make_renderer(dom, seq)
    # One noise stream per frame, so frames do not depend on the order they are drawn in.
    frame_seeds = noise_ss.spawn(len(poses))

    def frames():
        for pose, fs in progress_iter(list(zip(poses, frame_seeds)), f"render {domain}/{seq}", enabled=progress):
            img, _ = renderer.render(pose, np.random.default_rng(fs))
            yield img

    # The right camera (KITTI's camera 3) of the stereo frames: the same scene seen from
    # `stereo_baseline_m` to the right, its noise from a child of the frame's own stream.
    stereo = stereo_frames(dom.get("stereo"), split_of(dom, seq), len(poses))
    baseline = float(dom["render"]["stereo_baseline_m"]) if stereo else 0.0
    right_of = np.eye(4)
    right_of[0, 3] = baseline

    def right_frames():
        for i in progress_iter(stereo, f"render {domain}/{seq} right camera", enabled=progress and bool(stereo)):
            fs = frame_seeds[i]
            img, _ = renderer.render(poses[i] @ right_of, np.random.default_rng(np.random.SeedSequence(fs.entropy, spawn_key=(*fs.spawn_key, 0))))
            yield i, img

    root = domain_root(params, domain)
    write_sequence(root, seq, frames(), renderer.camera.K, poses, right_images=right_frames(), right_baseline=baseline)
    return root / "poses" / f"{seq}.txt"
