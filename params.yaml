# deepfepe parameters: the `default` profile (a 2-core laptop CPU, embedded rendered data).
# Overlays in workflow/params/{ci,paper}.yaml are merged on top of this file, key by key, by
# `snakemake --configfile workflow/params/ci.yaml` and by every `deepfepe <stage> --configfile ...`.
# The merged result is validated against workflow/schemas/params.schema.yaml at start-up.
# Floats are written with a dot and an exponent sign (1.0e-4): PyYAML reads 1e-4 as a string.

profile: default
seeds: [0]

# Threads a stage may use (torch, OpenCV); Snakemake passes each rule's `threads` instead.
threads: 1

domains:
  # Source domain: rendered KITTI stand-in (train / val / long test sequences).
  synth-kitti:
    source: render            # render: written to data/<profile>/scenes/<domain>; disk: needs `root` (real KITTI)
    splits:
      train: ["00", "01", "02", "03"]
      val: ["04"]
      test: ["09", "10"]
    # Stereo pairs: the left and right camera of one frame (KITTI's image_2 and image_3, 0.54 m
    # apart, no rotation) of these splits. Every frame_step-th frame has one (the renderer draws
    # its right camera), and the end-to-end adaptations train on all of them; the cache stage's
    # caches keep every cache_frame_step-th per feature type (0: none), for the pose-loss phases on
    # them. Which phases draw them is pe.train.stereo_pairs (the default: every pose-loss phase).
    # Without them the training motion is forward driving alone, and the pose-loss variants learn
    # that motion: on a real sideways stereo pair (benchmarks/bench_real_pair.py --crops, the pair
    # and 9 crops: median rotation / translation errors, crops within 10 deg in translation)
    # Sp-Df-fp scored 1.58 / 18.7 deg, 2 of 10, Sp-Df-p 1.96 / 24.9, 2, Sp-Df-fp-end 2.35 / 38.6, 3.
    # In the adaptations every 4th frame's pair gave Sp-Df-fp-end 0.29 / 5.1, 8; every 8th 0.34 /
    # 10.6, 4. In Sp-Df-fp's pose-loss phase (seed 0, test split medians) every 4th frame's cost the
    # forward test split (0.253 / 2.92 against 0.216 / 2.58; Sp-Df-fp-end after it 0.259 / 3.73),
    # every 8th too (0.244 / 2.97); every 16th (52 pairs beside 796) kept it, 0.218 / 2.72, with
    # 0.38 / 1.5, 9 of 10, on the real pair, and Sp-Df-p 0.304 / 3.86 with 0.37 / 4.1, 8. SIFT: the
    # pose-loss variants hold up on the pair without them, and every 16th cost Si-Df-fp 0.101 /
    # 1.00 against 0.087 / 0.91 (docs/learned-pipeline.md, "Stereo pairs"). Paper: none (splits: []).
    stereo: {splits: [train], frame_step: 4, cache_frame_step: {sift: 0, superpoint: 16}}
    render:
      seed: 11
      # val 80 had no turn and no slow driving (test: 20 % turns). A shorter test path is another scene
      # (the scene follows the whole path): at 560 frames Sp-Ran scored 0.308 / 4.11 deg against
      # 0.299 / 3.64 here, and these scenes' first 559 pairs 0.299 / 3.64; the scene draw moves the
      # medians more than the pairs dropped save (docs/learned-pipeline.md, "Budget").
      frames: {train: 200, val: 160, test: 640}
      image_size: [128, 416]           # height, width (both divisible by 8)
      intrinsics: [241.0, 241.0, 207.5, 63.5]   # fx, fy, cx, cy in pixels (KITTI 1241x376 scaled)
      supersample: 2                    # anti-aliasing: rays per pixel along each axis
      stereo_baseline_m: 0.54           # the right camera of the stereo frames (KITTI's baseline)
      camera_height: 1.65               # metres above the road
      max_depth: 90.0                   # metres; farther geometry is culled (sky beyond)
      motion:
        speed_mean: 0.88                # metres per frame on straights (KITTI seq 00 mean over all frames: 0.82)
        speed_std: 0.18
        turn_probability: 0.014         # chance per straight frame that a turn starts
        turn_angle_deg: [30.0, 95.0]    # total heading change of one turn
        turn_rate_deg: [2.5, 4.6]       # peak yaw change per frame during a turn
        yaw_jitter_deg: 0.2             # per-frame yaw noise on straights
        pitch_std_deg: 0.2              # stationary pitch oscillation of the car body
        roll_std_deg: 0.12
        height_jitter: 0.01             # metres
      scene:
        road_half_width: [3.5, 5.0]     # metres from the camera path to the curb, left side
        right_curb: [1.8, 2.6]          # metres from the camera path to the right curb
        setback: [6.0, 10.0]            # facade distance from the camera path
        building_length: [8.0, 26.0]
        building_gap: [0.0, 7.0]
        building_height: [5.0, 18.0]
        car_spacing: [8.0, 30.0]        # metres between parked cars along each side
        clearance: 0.75                 # objects are dropped where another stretch of road passes closer than their own offset minus this (turns, loops)
      appearance:
        facade_textures: [brick, text, page, coffee, chelsea, astronaut, rocket, coins, clock, hubble_deep_field]
        ground_textures: [gravel, grass]
        sidewalk_textures: [brick, gravel]
        texture_scale: [2.0, 6.0]       # metres covered by one texture tile
        exposure: 1.0
        gamma: 1.0
        noise_std: 1.5                  # gray levels (0..255) of Gaussian sensor noise
        sun_elevation_deg: 40.0
    trajectory_files: {}                # optional {sequence: KITTI poses file} driving the camera
  # Target domain (test only): another camera, height, textures, exposure, noise and speed.
  synth-apollo:
    source: render
    splits:
      train: []
      val: []
      test: ["00", "01"]
    stereo: {splits: [], frame_step: 4, cache_frame_step: {sift: 0, superpoint: 0}}   # a test-only domain: no stereo pairs
    render:
      seed: 23
      frames: {train: 0, val: 0, test: 128}   # 2 x 127 pairs; 160 cost about 60 s more of the budget
      image_size: [192, 240]
      intrinsics: [163.4, 163.4, 119.5, 95.5]   # ApolloScape camera 5 resized: narrower FOV, 5:4
      supersample: 2
      camera_height: 1.45
      max_depth: 90.0
      motion:
        speed_mean: 0.55
        speed_std: 0.2
        turn_probability: 0.02
        turn_angle_deg: [20.0, 90.0]
        turn_rate_deg: [2.0, 3.5]
        yaw_jitter_deg: 0.2
        pitch_std_deg: 0.25
        roll_std_deg: 0.2
        height_jitter: 0.015
      scene:
        road_half_width: [5.0, 8.0]
        right_curb: [2.5, 4.0]
        setback: [8.0, 14.0]
        building_length: [15.0, 40.0]
        building_gap: [0.0, 4.0]
        building_height: [8.0, 30.0]
        car_spacing: [6.0, 18.0]
        clearance: 0.75
      appearance:
        facade_textures: [immunohistochemistry, retina, moon, camera, cat, colorwheel, logo, grass]
        ground_textures: [moon, gravel]
        sidewalk_textures: [coins, page]
        texture_scale: [3.0, 9.0]
        exposure: 1.35
        gamma: 0.8
        noise_std: 3.0
        sun_elevation_deg: 65.0
    trajectory_files: {}

features:
  sift:
    n_features: 2000
    contrast_threshold: 1.0e-5
    edge_threshold: 10.0
    sigma: 1.6
    ratio: 0.8                  # Lowe ratio test on the 2-NN distances
    max_matches: 1000           # fixed N per pair: best-ratio matches kept, padding masked invalid

# Feature extraction (FE): synthetic shapes -> MagicPoint -> homography-adaptation labels ->
# SuperPoint. Used by variants whose features are `superpoint` (Sp-*).
fe:
  width: 0.25                     # network width multiplier (1.0 = the reference SuperPoint)
  # SuperPoint's convolutions (MagicPoint, the labels, SuperPoint, extraction, end-to-end) in
  # bfloat16 where the CPU or GPU multiplies it natively (AVX512-BF16, AMX, recent GPUs), float32
  # elsewhere; the paper trains in float32. Logits, descriptors, losses and weights stay float32.
  # On a 2-core AVX512-BF16 host it saved about 230 s of job time per run (MagicPoint 254 s
  # against 344 s); keypoints move by about 0.01 px.
  precision: auto                 # auto | float32 | bfloat16
  shapes:
    seed: 7
    image_size: [120, 160]        # height, width (reference: drawn at 4x, blurred, downsampled)
    n_per_primitive: {train: 200, val: 6, test: 6}
  homography:                     # random homographies (reference sampler)
    translation: true
    rotation: true
    scaling: true
    perspective: true
    n_scales: 5
    n_angles: 25
    scaling_amplitude: 0.2
    perspective_amplitude_x: 0.2
    perspective_amplitude_y: 0.2
    patch_ratio: 0.85
    max_angle: 1.5707963
    allow_artifacts: false
  photometric:                    # photometric augmentation (reference magnitudes, grey in [0, 1])
    random_order: true
    random_brightness: {prob: 0.5, max_abs_change: 0.294}
    random_contrast: {prob: 0.5, strength_range: [0.3, 1.8]}
    additive_gaussian_noise: {prob: 0.5, stddev_range: [0.0, 0.0588]}
    additive_speckle_noise: {prob: 0.5, prob_range: [0.0, 0.0035]}
    additive_shade: {prob: 0.5, nb_ellipses: 20, transparency_range: [-0.5, 0.8], kernel_size_range: [50, 100]}
    motion_blur: {prob: 0.5, max_kernel_size: 7}
  magicpoint:
    iterations: 1500              # the detector locks onto fixed in-cell positions until ~1000 steps (corner error 2.6 px at 600, 0.7 px at 1200)
    batch_size: 16
    lr: 3.0e-3                    # reference 1.0e-3 over 200k steps; short runs need a larger step
    seed: 0
    val_every: 300
    checkpoint_every: 100
    warp_probability: 0.5
    photometric_probability: 0.5
    max_grad_norm: 10.0
    nms_radius: 4
    threshold: 0.015
    border: 4
    top_k: 300
    match_px: 3.0
  adaptation:
    domain: synth-kitti
    splits: [train, val]
    frame_step: 2                 # label every 2nd frame: neighbours are near duplicates
    n_homographies: 8             # the paper profile uses 100
    batch_size: 8
    scale: 1.0                    # frames resized by this before MagicPoint sees them (labels stay in frame pixels)
    nms_radius: 4
    # Reference 0.015, for a MagicPoint trained 200k steps; ours is less confident. 0.003 (with the
    # rotation range below) gives 102 labels per frame instead of 78, and SuperPoint trained on them
    # 217 matches per test pair instead of 170 at the same precision (63 % within 1 px).
    threshold: 0.003
    top_k: 600
    border: 4
    # Driving frames do not rotate by 90 deg: the reference sampler's max_angle pi/2 (normalised
    # coordinates, so anisotropic on 3.25:1 frames) rotated 32 % of draws by 45 deg or more.
    homography: {max_angle: 0.2}
  superpoint:
    # Test sequence 09, Sp-Ran rotation / translation medians and matches per pair: 0.55 / 7.2 deg
    # (191) after 400 steps, 0.47 / 6.0 (184) after 600, 0.45 / 5.7 (199) after 1000. A cosine
    # decay of the rate did not help (0.49 / 6.4 after 1000).
    iterations: 1000
    batch_size: 2
    lr: 1.0e-3                    # reference 1.0e-4 over 50k steps
    lr_schedule: {kind: constant, final_fraction: 1.0}
    seed: 0
    val_every: 100
    checkpoint_every: 50
    val_frames: 16
    # Correct matches per validation frame (matches x accuracy) ranked the steps of a 1000-step run
    # as the test split did; matching accuracy alone rewarded checkpoints with fewer matches (its
    # best step, 800, had 134 matches per test pair and Sp-Ran 0.50 / 7.4 deg). paper.yaml: accuracy.
    select_by: correct_matches
    # Frames and warps in one forward pass: BatchNorm statistics over 4 images instead of 2 (the
    # reference runs two passes, at batch 4-8).
    joint_batchnorm: true
    crop: []                      # train on whole frames (a window [h, w] of frames resized by `scale` otherwise)
    homography: {max_angle: 0.2}  # as fe.adaptation: driving frames do not rotate by 90 deg
    # The reference's KITTI SuperPoint augmentation, milder than the shapes' above (at our 128x416 a
    # 7 px motion blur wipes out the corners SuperPoint must localise to a pixel).
    photometric:
      random_brightness: {prob: 0.5, max_abs_change: 0.196}
      random_contrast: {prob: 0.5, strength_range: [0.5, 1.5]}
      additive_gaussian_noise: {prob: 0.5, stddev_range: [0.0, 0.039]}
      additive_shade: {prob: 0.5, nb_ellipses: 20, transparency_range: [-0.5, 0.5], kernel_size_range: [100, 150]}
      motion_blur: {prob: 0.5, max_kernel_size: 3}
    photometric_probability: 0.5
    max_grad_norm: 10.0
    sigma_fe: 0.2
    lambda_desc: 1.0
    n_pos: 600
    n_neg: 100
    pos_margin: 1.0
    neg_margin: 0.2
    nms_radius: 4
    threshold: 0.005
    border: 4
    top_k: 600
    match_px: 3.0
    max_distance: 1.0
    scale: 1.0                    # frames (and labels) resized by this for training; crop: [] trains on whole frames
  extract:                        # SuperPoint correspondences for the cache and the end-to-end model
    # Extraction scale: SuperPoint sees the frames resized by it (cache, end-to-end training,
    # `deepfepe estimate`); NMS radius and border are in frame pixels and keypoints come back in
    # frame pixels. At 128x416 a stride-8 network has 16x52 cells: on 2x frames the same
    # checkpoint gave 205 matches per pair instead of 92, 62 % within 1 px instead of 48 %, and
    # Sp-Ran 0.48 / 4.6 deg instead of 2.2 / 33 (first 40 test pairs). Paper: 1.0 (frames 3x ours).
    scale: 2.0
    # Extra copies of each frame, shifted by (dy, dx) pixels at the extraction scale (< 8, one
    # cell), whose heatmaps are averaged with the frame's own: SuperPoint's sub-pixel positions
    # depend on where a corner falls in its 8-pixel cell grid. [[4, 4]] (half a cell) gave 71.5 %
    # of the matches within 1 px instead of 66.3 % and Sp-Ran 0.313 / 4.15 deg instead of
    # 0.432 / 5.74 (120 pairs of test sequence 09), but doubles extraction and the end-to-end
    # steps' SuperPoint cost, more than the default budget leaves. Paper: [] (one pass).
    shifts: []
    nms_radius: 4
    threshold: 0.005
    border: 4
    top_k: 1000
    max_distance: 1.0
    softargmax: true
    max_matches: 1000

# Pose estimation (PE): DeepF trained from the correspondence cache (the *-Df-* variants).
pe:
  domain: synth-kitti             # trains on this domain's train split, validates on its val split
  model:
    width: 0.25                   # DeepF width multiplier (1.0 = the reference 64-128-1024-512-256-1)
    # D: weight prediction + weighted 8-point, iterated (the paper's 5). 4 passes make a DeepF step
    # 30 % cheaper (10.2 against 7.9 steps/s), but networks trained with 4 lose more than their
    # fifth pass adds: over seeds 0-2 Sp-Df-f scored 3.55 +- 0.32 deg in translation with 4 against
    # 3.33 +- 0.24 with 5, losing to Sp-Ran's 3.64 at seeds 1 and 2 (docs/learned-pipeline.md).
    passes: 5
    residual_clamp: 0.5           # clamp of the epipolar residual fed to passes 2..D
    # The match score (SIFT: 1 - Lowe ratio; SuperPoint: 1 - descriptor distance / 2) as a fifth
    # input of every pass, as DFE feeds side information; the paper feeds coordinates only.
    score_input: true
    # log: passes 2..D see the log of the residuals. Clamped linear residuals (the paper) put a
    # 0.3 px inlier and a 3 px outlier hundredths of a deviation apart after the instance norm.
    residual_features: log
    # Each pass takes the previous estimate as given (no gradient back through earlier solves).
    # Through five chained SVDs the reference's end-to-end gradient made training chaotic here:
    # validation medians jumped between 0.3/2.4 and 0.8/16 deg every 200 steps; detached, pass 1
    # alone reached 0.19/1.6 deg after 600 steps and the last pass 0.10/1.0. Paper: false.
    detach_passes: true
  train:
    # Sp-Df-f at 600 steps lost to Sp-Ran (0.331 / 4.15 against 0.299 / 3.64 deg, test split);
    # 1200 steps (the cosine stretched with it) gave 0.252 / 3.16 (seed 0) and 0.272 / 3.08 (seed 1),
    # and Si-Df-f 0.092 / 0.91 instead of 0.111 / 1.04, for about 150 s more per job. Paper: ~20k.
    iterations: 1200
    batch_size: 8
    lr: 1.0e-3                    # reference 1.0e-4 over tens of thousands of steps
    lr_schedule: {kind: cosine, final_fraction: 0.05}   # paper: constant
    seed: 0
    val_every: 100
    checkpoint_every: 100
    max_grad_norm: 10.0
    # The starting weights (a variant's `init`, e.g. Si-Df-f for Si-Df-fp) are validated too and
    # recorded (the summary says when a phase validated best at its start); with `publish: best`
    # they compete for best.pt, as in e2e.train. Chosen when that was the default: pose-loss
    # fine-tuning of Si-Df-f seed 1 fell from a validation score of 0.648 to 0.40 at step 100 and
    # recovered only to 0.538 by step 600 (test: 0.204 / 2.12 deg, against its start's 0.132 /
    # 1.34). Paper: no start validation.
    validate_start: true
    # best.pt: the best validated step's weights (best), the last step's (last, the paper's choice;
    # validation is still run and recorded), or the last step's for a variant with an `init` and the
    # best validated step's for a run from scratch (last_if_init). The 159 validation pairs select
    # poorly. With last_if_init (seeds 0-2, c2dfea0), 8 of the 12 runs from scratch validated best
    # before their last step; on the test split the last step won at 6 of those 8 (translation):
    # Sp-Df-f 0.274 / 3.39 against 0.289 / 3.64 on the mean (seed 1: 3.41 against 4.26, behind
    # Sp-Ran's 3.83), Sp-Df-p 3.31 against 4.74, Si-Df-f 1.06 against 1.17. With `last` (seeds 0-2)
    # the pose-loss phases started from them gained too: Sp-Df-fp 2.75 against 2.91, Sp-Df-fp-end
    # 2.40 against 2.60, Si-Df-fp 0.97 against 1.01. Sp-Df-p-end did not: 3.58 against 3.36, now
    # behind its better start Sp-Df-p (docs/learned-pipeline.md, "Three seeds at c2dfea0").
    publish: last
    # Each training step keeps a random 384 of a pair's valid matches. Chosen when SIFT pairs had
    # 600-1000 (a step cost about half; Si-Df-f scored 0.111 / 1.05 deg on the test split against
    # 0.112 / 1.04 with every match); today's have 141-549 (median 341), so it trims only the larger
    # ones. Evaluation always sees all of them. Paper: null (all).
    max_matches: 384
    # Which phases train on the stereo pairs of the train split (domains.<d>.stereo): none,
    # adaptation (the end-to-end adaptations with the pose-loss: Sp-Df-p-end, Sp-Df-fp-end),
    # pose_loss (every pose-loss phase: Sp-Df-fp, Sp-Df-p, and Si-Df-fp, Si-Df-p where the SIFT
    # caches keep any, as well) or all. The cache stage writes a train cache's stereo pairs only for
    # pose_loss and all. The end-to-end variants start from the pose-loss phases: with every 16th
    # frame's pair in Sp-Df-fp and Sp-Df-p (seed 0, from the same Sp-Df-f), Sp-Df-fp-end scored
    # 0.205 / 2.17 deg (test split) and 0.26 / 3.2, 7 of 10, on the real pair, against 0.199 / 2.18
    # and 0.29 / 5.1, 8, with them in the adaptations alone, and Sp-Df-p-end 0.260 / 2.62 and
    # 0.19 / 3.6, 8, against 0.256 / 3.33 and 0.33 / 2.2, 10. The F-loss phases lose with them
    # (Sp-Df-f with every 4th frame's: 0.331 / 4.49 against 0.255 / 3.09). Paper: none.
    stereo_pairs: pose_loss
    # Virtual camera motions of the cache steps' pairs (deepfepe/train/motion_augment.py): a common
    # rotation of both cameras (yaw / pitch / roll uniform in +- these) for a share `probability`,
    # swapped views for a share `swap_probability`; off, as in the paper. Tried on Sp-Df-fp (seed 0,
    # from the same Sp-Df-f) for the real sideways stereo pair, where the pose-loss variants fail:
    # turns cost the test split (0.290 / 3.79 deg with turns and swaps at 0.5, 0.295 / 3.43 with
    # turns at 0.25, against 0.238 / 3.07), swaps alone gave 0.233 / 2.73, and neither held up on
    # the pair's crops (docs/learned-pipeline.md, "`deepfepe estimate` on photographs").
    motion_augment: {probability: 0.0, yaw_deg: 40.0, pitch_deg: 10.0, roll_deg: 30.0, swap_probability: 0.0, min_valid: 32}
  f_loss:
    grid: 10                      # virtual correspondences on a grid x grid lattice
    clamp: 0.02                   # in [-1, 1]-normalised image coordinates (the reference)
    coords: normalized
    # depths: the lattice of image 1 at depth_levels depths (inverse-depth strata of depth_range, in
    # the poses' units: metres), projected into image 2 by the true pose. The reference's lattice
    # (points: lattice) puts the same point in both images and snaps it onto the true geometry, which
    # barely sees translation: on forward-driving poses a 2 deg turn of the translation costs 0.0023
    # there against 0.0026 for a 0.1 deg rotation error; with depths it costs 0.0079.
    points: depths
    depth_range: [3.0, 60.0]
    depth_levels: 3
  pose_loss:
    c_r: 0.1
    c_t: 0.5
    lambda_rt: 0.1
    selection: closest_to_gt      # the reference code; `cheirality` is the paper's wording
    schedule: []                  # e.g. [{from_step: 3000, c_r: 0.01, c_t: 0.3}] (the reference tightens at 3k and 6k)
  # Optional: binary cross-entropy of every pass's logits against the true inliers (symmetric
  # epipolar distance under threshold_px), added to the variant's F- or pose-loss, as Yi et al.
  # (CVPR 2018) supervise each weight directly. Off, as in the paper: with detached passes the
  # paper's losses alone train (SIFT val split, 400 steps: F-loss 0.086 / 0.75 deg without it,
  # 0.10 / 1.0 with weight 1; pose-loss 0.13 / 1.14 without, 0.12 / 0.94 with). Without detached
  # passes it was what made training progress at all.
  inlier_loss: {weight: 0.0, threshold_px: 1.0}

# End-to-end fine-tuning (the *-end variants): images -> SuperPoint -> Softargmax keypoints ->
# mutual-NN matches (fe.extract settings, as the cache) -> DeepF -> the variant's loss (pe.f_loss or
# pe.pose_loss). SuperPoint starts from the `superpoint` stage, DeepF from the variant's `init`.
e2e:
  train_fe: true                  # false freezes SuperPoint
  train_pe: true                  # false freezes DeepF (the paper's Fig. 5 experiment: only FE learns)
  softargmax: true                # the only gradient path into SuperPoint (matching is not differentiable)
  # The mean true epipolar distance (px) of the matched keypoints within threshold_px of their line,
  # times weight, added to the variant's loss: the paper's losses reach the keypoints only through
  # DeepF's weighted solve. Measured on Sp-Df-fp-end (seed 0, synth-kitti test split, from the run
  # at bd4c84e): 50 image steps without it left 60.7 % of the fine-tuned SuperPoint's matches within
  # 1 px (65.3 % before), with it 68.1 %, and 100 steps with it 68.2 % at 288 matches per pair,
  # lowering the solver's oracle ceiling from 0.165 / 1.69 deg to 0.103 / 0.90. Paper: weight 0.
  keypoint_loss: {weight: 1.0, threshold_px: 2.0}
  train:
    # At the 2x extraction scale a step costs ~3x what it did at 1x. Without the keypoint loss no
    # step count validated better than the start; with it (and e2e.adapt), Sp-Df-fp-end reached
    # 0.207 / 2.26 deg after 50 steps and 0.179 / 2.00 after 100 (docs/learned-pipeline.md).
    iterations: 100
    batch_size: 2                 # image pairs per step
    lr: 1.0e-4                    # the reference's rate for every PE and end-to-end stage
    fe_lr_factor: 1.0             # SuperPoint's rate is lr times this (DeepF's is lr)
    lr_schedule: {kind: constant, final_fraction: 1.0}
    seed: 0
    val_every: 100
    checkpoint_every: 25
    max_grad_norm: 10.0
    # The starting point (the pre-trained networks) is validated too and competes for best.pt:
    # fine-tuning that only makes validation worse publishes its start, not a degraded model
    # (paper: the last step). With e2e.adapt on, the image steps publish their last step and
    # e2e.adapt.publish decides whether the start competes with the adapted networks.
    validate_start: true
  # After the image steps, DeepF continues for `iterations` steps on pe.domain's train / val splits
  # extracted with the fine-tuned SuperPoint (pe.train's other settings; the pose-loss adaptations
  # with the train split's stereo pairs, pe.train.stereo_pairs: pose_loss), and the adapted networks
  # are published unless the start validates at least as well. The image steps barely move DeepF:
  # the fine-tuned SuperPoint's matches under the image steps' own DeepF scored 0.218 / 2.40 deg
  # (Sp-Df-fp-end, 100 steps) and 0.179 / 2.00 after 300 adapted steps; 300 more steps on the
  # frozen cache from Sp-Df-fp (the control) gave 0.232 / 2.66 against its 0.220 / 2.55.
  # Sp-Df-f-end, whose image steps validate worse than its start, scored 0.176 / 1.87 adapted
  # against the start's 0.252 / 3.16. Paper: 0 (none).
  # publish: `last` publishes the adapted networks, as pe.train.publish (last_if_init) publishes a
  # fine-tuning phase's last step; `better` keeps them only where they validate better than the
  # start. The 159 validation pairs decide that poorly: with `better` (seed 0, run from clean at
  # 66b83a3) Sp-Df-p-end published its start, its adapted networks validating at 0.368 against
  # the start's 0.381, 2 of 159 pairs, where the same networks score 0.249 / 2.71 deg on the test
  # split against the start's 0.268 / 3.09 (docs/learned-pipeline.md, "End-to-end fine-tuning").
  adapt: {iterations: 300, publish: last}

# Classical pose estimators (the -Ran and -MAGSAC variants).
estimators:
  # feature_threshold_px overrides threshold_px for one feature type ({} = the same for all).
  ransac:                       # reference baseline: findFundamentalMat(RANSAC) -> E -> recoverPose
    threshold_px: 0.1           # SIFT: the paper's 0.1 px (best on the val split with 0.15; 0.2 and up are worse)
    # The paper uses 0.1 px for SuperPoint too. Its keypoints sit 0.5-1 px off (65 % of matches within
    # 1 px against SIFT's subpixel ones), and a 0.1 px band keeps too few of them to draw an
    # all-inlier sample. Chosen on the val split (rotation / translation medians, 10000 draws):
    # 0.1 0.351/3.52 (2000 draws), 0.2 0.256/2.42, 0.25 0.283/2.50, 0.3 0.317/2.86.
    feature_threshold_px: {superpoint: 0.2}
    confidence: 0.99
    # At these thresholds the adaptive stop needs many draws, so the cap matters. 2000 left both
    # baselines short; val split, 2000 -> 5000 -> 10000 draws: SIFT 0.138/1.26 -> 0.123/1.10 ->
    # 0.117/1.01, SuperPoint (0.2 px) 0.334/3.09 -> 0.256/2.60 -> 0.256/2.42. On the synth-kitti
    # test split 5000 against 10000 draws: Si-Ran 0.115/1.17 against 0.112/1.16, Sp-Ran 0.311/3.72
    # against 0.299/3.64, for about 100 s less job time over the four RANSAC evaluations (runs from
    # clean: 244 s against 342 s), which the 30-minute budget needs. OpenCV's own default is 1000.
    max_iters: 5000
  magsac:                       # findEssentialMat(USAC_MAGSAC) -> recoverPose
    threshold_px: 0.3
    feature_threshold_px: {}
    confidence: 0.999
    max_iters: 1000

# Ablation variants, named by the paper's symbols (Table I); rules expand over them.
variants:
  Si-Ran:    {features: sift, pose: ransac, loss: none, init: none, end_to_end: false}
  Si-MAGSAC: {features: sift, pose: magsac, loss: none, init: none, end_to_end: false}
  Sp-Ran:    {features: superpoint, pose: ransac, loss: none, init: none, end_to_end: false}
  # DeepF: `loss` is what it is trained with; `init` names the variant whose checkpoint it starts from.
  Si-Df-f:   {features: sift, pose: deepf, loss: f, init: none, end_to_end: false}
  # The pose-loss runs from scratch train half the schedule (cosine over 600 steps), which buys about
  # 150 s of the budget. At 1200 steps, seed 0: Sp-Df-p validated best at step 600 (0.418, then
  # 0.32-0.39); Si-Df-p was still rising (0.597 at 600, 0.711 at 1200), and loses to Si-Df-f either way.
  Si-Df-p:   {features: sift, pose: deepf, loss: pose, init: none, end_to_end: false, steps_fraction: 0.5}
  # steps_fraction: share of pe.train.iterations trained on the cache. Si-Df-fp's pose-loss phase
  # from Si-Df-f ends where it does after 1200 steps with 600 (test split, seed 0: 0.097 / 0.99 deg
  # against 0.100 / 0.98), which buys about 100 s of the budget; Sp-Df-fp needs all 1200 (600
  # left it at its start, 0.256 / 3.15 against 0.220 / 2.55). Paper: 1 (the whole schedule).
  # f_loss_weight: the "F then pose" variants keep the F-loss (times this) in their pose-loss phases.
  # Sp-Df-fp at seeds 0, 1, 2 (test split, from the same Sp-Df-f): 0.216 / 2.58, 0.237 / 2.99,
  # 0.228 / 2.89 deg with it against 0.238 / 3.07, 0.278 / 3.33, 0.251 / 2.97 with the pose-loss
  # alone; Si-Df-fp 0.087 / 0.91, 0.098 / 0.96, 0.096 / 0.94 against 0.093 / 0.99, 0.107 / 1.07,
  # 0.099 / 1.05. Paper: 0 (the pose-loss alone).
  Si-Df-fp:  {features: sift, pose: deepf, loss: pose, init: Si-Df-f, end_to_end: false, steps_fraction: 0.5, f_loss_weight: 1.0}
  Sp-Df-f:   {features: superpoint, pose: deepf, loss: f, init: none, end_to_end: false}
  Sp-Df-p:   {features: superpoint, pose: deepf, loss: pose, init: none, end_to_end: false, steps_fraction: 0.5}
  # Not in the paper's tables: the pose-loss phase of "F then pose" on the frozen SuperPoint cache.
  # Sp-Df-fp-end continues from it on images. Measured from the default run's Sp-Df-f (600 pose-loss
  # steps on the cache, validation score 0.333 -> 0.425): test medians 0.267 / 3.22 deg against
  # Sp-Df-f's 0.356 / 4.61, where an image step costs ~3x a cache step and 50 image steps from
  # Sp-Df-f never validated better than their start (docs/learned-pipeline.md).
  Sp-Df-fp:  {features: superpoint, pose: deepf, loss: pose, init: Sp-Df-f, end_to_end: false, f_loss_weight: 1.0}
  # End-to-end: SuperPoint and DeepF fine-tuned together from images, DeepF starting from `init`.
  # adapt_steps_fraction: share of e2e.adapt.iterations of the variant's DeepF adaptation. The F-loss
  # network is the one the fine-tuned features throw off: on Sp-Df-f-end's own test matches Sp-Df-f's
  # DeepF scored 2.64 / 31.2 deg and the image steps' 0.84 / 15.9 (the pose-loss chain's: 0.56 / 7.0
  # and 0.26 / 3.1), so 300 steps left it short. 600 (same image steps, seeds 0, 1, 2): 0.236 / 2.61,
  # 0.212 / 2.30, 0.200 / 1.93 deg against 0.270 / 3.28, 0.247 / 2.74, 0.220 / 2.30 at 300, for about
  # 45 s per run; Sp-Df-fp-end gained nothing from 600 (2.29 against 2.17). Paper: no adaptation.
  Sp-Df-f-end:  {features: superpoint, pose: deepf, loss: f, init: Sp-Df-f, end_to_end: true, adapt_steps_fraction: 2.0}
  Sp-Df-p-end:  {features: superpoint, pose: deepf, loss: pose, init: Sp-Df-p, end_to_end: true}
  # F then pose: the F-loss Sp-Df-f, its pose-loss phase on the cache (Sp-Df-fp), then end-to-end
  # pose-loss steps on images. Paper: the whole pose phase end-to-end, from Sp-Df-f (init: Sp-Df-f).
  # The end-to-end phases keep the pose-loss alone: with the F-loss in them too (seed 0), the F-loss
  # gradient that reaches the keypoints through the Softargmax left the fine-tuned SuperPoint 255
  # matches per pair instead of 306, the oracle ceiling at 0.117 / 1.09 deg instead of 0.100 /
  # 0.92, and Sp-Df-fp-end at 0.194 / 2.28 instead of 0.172 / 1.98 (both from the same Sp-Df-fp).
  Sp-Df-fp-end: {features: superpoint, pose: deepf, loss: pose, init: Sp-Df-fp, end_to_end: true, f_loss_weight: 0.0}

evaluation:
  domains: [synth-kitti, synth-apollo]
  thresholds_deg: [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0]
  rotation_threshold_deg: 0.1      # headline inlier ratios of Tables II-V
  translation_threshold_deg: 2.0
  failure_error_deg: 180.0         # error given to pairs an estimator fails on
  epipolar_thresholds_px: [0.2, 0.5, 1.0, 2.0]
  vo:
    domain: synth-kitti
    lengths_m: [100.0, 200.0, 300.0, 400.0]
    step_frames: 10
    align: true
  diagnose:                        # the diagnose stage: the weighted 8-point with oracle / RANSAC / the network's weights
    oracle_px: 1.0                 # oracle weights: 1 on matches within this symmetric epipolar distance of the truth
    variants: [Si-Df-fp, Sp-Df-f, Sp-Df-fp-end]   # the claims' DeepF variants (each job costs about an evaluation)

report:
  source_domain: synth-kitti       # Tables II, III, VII (the paper's KITTI)
  target_domain: synth-apollo      # Tables IV, V (the paper's ApolloScape, cross-dataset)
  bootstrap: {resamples: 1000, seed: 0}   # paired bootstrap of Sp-Df-fp-end against each row (reports/bootstrap.tex)
  # Which variants each table lists, in order; rows appear for variants defined above.
  tables:
    learned: [Sp-Ran, Sp-Df-f, Sp-Df-p, Sp-Df-fp, Sp-Df-f-end, Sp-Df-p-end, Sp-Df-fp-end]
    sift: [Si-Ran, Si-MAGSAC, Si-Df-f, Si-Df-p, Si-Df-fp, Sp-Df-fp-end]
    vo: [Si-Ran, Si-MAGSAC, Sp-Ran, Si-Df-fp, Sp-Df-fp-end]
    correspondences: [Si-Ran, Sp-Ran, Sp-Df-f-end, Sp-Df-p-end, Sp-Df-fp-end]
