# `paper` profile: the paper's scale. Rendered test sequences of more than 1 km at KITTI's
# resolution and the KITTI VO segment lengths (100..800 m). For real KITTI / ApolloScape add
# workflow/params/real-kitti.yaml after this file (see README).
profile: paper
domains:
  synth-kitti:
    splits:
      train: ["00", "01", "02", "03", "04", "05", "06", "07"]
      val: ["08"]
      test: ["09", "10"]
    stereo: {splits: [], frame_step: 4, cache_frame_step: {sift: 0, superpoint: 0}}   # the paper trains on consecutive frames only
    render:
      frames: {train: 1000, val: 400, test: 1400}
      image_size: [376, 1240]
      intrinsics: [718.856, 718.856, 607.1928, 185.2157]
      max_depth: 120.0
  synth-apollo:
    render:
      frames: {train: 0, val: 0, test: 800}
      image_size: [600, 752]
      intrinsics: [512.1, 510.5, 374.7, 300.0]
evaluation:
  vo:
    lengths_m: [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0]
    step_frames: 10
# Feature extraction at the reference code's scale: full-width SuperPoint, 10k shapes
# per primitive, 100 homographies for adaptation on every frame, the reference schedules.
fe:
  width: 1.0
  precision: float32              # the reference trains in float32
  shapes:
    n_per_primitive: {train: 10000, val: 200, test: 500}
  magicpoint:
    iterations: 200000
    batch_size: 64
    lr: 1.0e-3
    val_every: 2000
    checkpoint_every: 1000
    threshold: 0.015
  adaptation:
    frame_step: 1
    n_homographies: 100
    batch_size: 25
    threshold: 0.015
    homography: {max_angle: 1.5707963}   # the reference sampler's full range
  superpoint:
    iterations: 50000
    batch_size: 4
    lr: 1.0e-4
    val_every: 2000
    checkpoint_every: 1000
    val_frames: 100
    select_by: matching_accuracy
    threshold: 0.015
    joint_batchnorm: false              # frames and warps in separate forward passes, as the reference
    homography: {max_angle: 1.5707963}
  extract:
    threshold: 0.015
    scale: 1.0                          # KITTI's own resolution (3x the default profile's frames)
# DeepF at the reference's widths and schedule (Adam 1e-4, clamps tightened at 3k and 6k steps),
# with the reference's inputs (coordinates only, clamped residuals), a gradient through all passes
# and no inlier loss. params.yaml says why the default profile departs from each.
pe:
  model:
    width: 1.0
    passes: 5                           # the reference's D
    score_input: false
    residual_features: clamped
    detach_passes: false
  inlier_loss: {weight: 0.0, threshold_px: 1.0}
  train:
    iterations: 10000
    batch_size: 8
    lr: 1.0e-4
    lr_schedule: {kind: constant, final_fraction: 1.0}
    val_every: 200
    validate_start: false               # the paper keeps the last step
    publish: last
    max_matches: null                   # every match in every step
    stereo_pairs: none                  # no stereo pairs (and domains.synth-kitti.stereo renders none)
    checkpoint_every: 200
  f_loss:
    points: lattice                     # the reference's snapped lattice of virtual matches
  pose_loss:
    schedule: [{from_step: 3000, c_r: 0.01, c_t: 0.3}, {from_step: 6000, c_r: 0.001, c_t: 0.1}]
e2e:
  keypoint_loss: {weight: 0.0, threshold_px: 2.0}   # only the variant's loss reaches the keypoints
  adapt: {iterations: 0}                # DeepF is not continued on the fine-tuned features' cache
  train:
    validate_start: false               # the paper keeps the fine-tuned model
# The paper's end-to-end "F then pose" starts its pose phase from Sp-Df-f (params.yaml runs most of
# that phase on the frozen cache first, as Sp-Df-fp).
# Its pose phases train with the pose-loss alone (f_loss_weight 0).
variants:
  Sp-Df-fp-end: {features: superpoint, pose: deepf, loss: pose, init: Sp-Df-f, end_to_end: true, f_loss_weight: 0.0}
  Si-Df-fp: {steps_fraction: 1.0, f_loss_weight: 0.0}        # the whole pose-loss schedule
  Sp-Df-fp: {f_loss_weight: 0.0}
  Si-Df-p: {steps_fraction: 1.0}
  Sp-Df-p: {steps_fraction: 1.0}
# The reference's RANSAC: 0.1 px for SuperPoint as for SIFT.
estimators:
  ransac:
    feature_threshold_px: {superpoint: 0.1}
