# JSON Schema (draft 2020-12) of the merged parameters (params.yaml + overlays).
# Every object is closed (additionalProperties: false) so a misspelt key stops the run.
# Cross-field rules that a schema cannot say (sorted thresholds, known variant names, image size
# divisible by 8, ...) are checked by deepfepe.config.validate after this schema.
$schema: "https://json-schema.org/draft/2020-12/schema"
title: deepfepe parameters
type: object
additionalProperties: false
required: [profile, seeds, threads, domains, features, fe, pe, e2e, estimators, variants, evaluation, report]
$defs:
  posint: {type: integer, minimum: 1}
  nonneg: {type: number, minimum: 0}
  posnum: {type: number, exclusiveMinimum: 0}
  range_pos:
    description: "[low, high] with 0 <= low <= high"
    type: array
    items: {type: number, minimum: 0}
    minItems: 2
    maxItems: 2
  seq_list:
    type: array
    items: {type: string, pattern: "^[0-9A-Za-z_-]+$"}
    uniqueItems: true
  texture_list:
    type: array
    minItems: 1
    items:
      type: string
      enum: [astronaut, brick, camera, cat, chelsea, coffee, coins, grass, gravel, moon, page,
             rocket, text, logo, clock, hubble_deep_field, immunohistochemistry, retina,
             colorwheel, checkerboard, noise, stripes]
  render:
    type: object
    additionalProperties: false
    required: [seed, frames, image_size, intrinsics, supersample, camera_height, max_depth, motion, scene, appearance]
    properties:
      seed: {type: integer, minimum: 0}
      frames:
        type: object
        additionalProperties: false
        required: [train, val, test]
        properties:
          train: {type: integer, minimum: 0}
          val: {type: integer, minimum: 0}
          test: {type: integer, minimum: 0}
      image_size:
        description: "[height, width] in pixels, each divisible by 8"
        type: array
        items: {type: integer, minimum: 16, maximum: 4096}
        minItems: 2
        maxItems: 2
      intrinsics:
        description: "[fx, fy, cx, cy] in pixels"
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 4
        maxItems: 4
      supersample: {type: integer, minimum: 1, maximum: 4}
      stereo_baseline_m: {type: number, exclusiveMinimum: 0, maximum: 5, description: "metres from the left camera to the right one (KITTI: 0.54), for the stereo frames of domains.<d>.stereo (required when it has splits)"}
      camera_height: {type: number, exclusiveMinimum: 0.2, maximum: 10}
      max_depth: {type: number, minimum: 10, maximum: 1000}
      motion:
        type: object
        additionalProperties: false
        required: [speed_mean, speed_std, turn_probability, turn_angle_deg, turn_rate_deg, yaw_jitter_deg, pitch_std_deg, roll_std_deg, height_jitter]
        properties:
          speed_mean: {type: number, exclusiveMinimum: 0, maximum: 5}
          speed_std: {$ref: "#/$defs/nonneg"}
          turn_probability: {type: number, minimum: 0, maximum: 1}
          turn_angle_deg: {$ref: "#/$defs/range_pos"}
          turn_rate_deg: {$ref: "#/$defs/range_pos"}
          yaw_jitter_deg: {$ref: "#/$defs/nonneg"}
          pitch_std_deg: {$ref: "#/$defs/nonneg"}
          roll_std_deg: {$ref: "#/$defs/nonneg"}
          height_jitter: {$ref: "#/$defs/nonneg"}
      scene:
        type: object
        additionalProperties: false
        required: [road_half_width, right_curb, setback, building_length, building_gap, building_height, car_spacing, clearance]
        properties:
          road_half_width: {$ref: "#/$defs/range_pos"}
          right_curb: {$ref: "#/$defs/range_pos"}
          setback: {$ref: "#/$defs/range_pos"}
          building_length: {$ref: "#/$defs/range_pos"}
          building_gap: {$ref: "#/$defs/range_pos"}
          building_height: {$ref: "#/$defs/range_pos"}
          car_spacing: {$ref: "#/$defs/range_pos"}
          clearance: {$ref: "#/$defs/nonneg"}
      appearance:
        type: object
        additionalProperties: false
        required: [facade_textures, ground_textures, sidewalk_textures, texture_scale, exposure, gamma, noise_std, sun_elevation_deg]
        properties:
          facade_textures: {$ref: "#/$defs/texture_list"}
          ground_textures: {$ref: "#/$defs/texture_list"}
          sidewalk_textures: {$ref: "#/$defs/texture_list"}
          texture_scale: {$ref: "#/$defs/range_pos"}
          exposure: {type: number, exclusiveMinimum: 0, maximum: 10}
          gamma: {type: number, exclusiveMinimum: 0, maximum: 5}
          noise_std: {type: number, minimum: 0, maximum: 64}
          sun_elevation_deg: {type: number, minimum: 0, maximum: 90}
  domain:
    type: object
    additionalProperties: false
    required: [source, splits]
    properties:
      source: {type: string, enum: [render, disk]}
      stereo:
        description: "stereo pairs (the left and right camera of one frame, KITTI's image_2 and image_3) of these splits: every frame_step-th frame has one (rendered with the right camera; the end-to-end adaptations' train caches take them all), and the cache stage's correspondence caches of each feature type take every cache_frame_step-th (a multiple of frame_step, 0: none); splits [] or no stereo key = none (the paper)"
        type: object
        additionalProperties: false
        required: [splits, frame_step, cache_frame_step]
        properties:
          splits:
            type: array
            uniqueItems: true
            items: {type: string, enum: [train, val, test]}
          frame_step: {type: integer, minimum: 1}
          cache_frame_step:
            description: "per feature type, every n-th frame's stereo pair in the cache stage's caches (a multiple of frame_step); 0 keeps none"
            type: object
            additionalProperties: false
            required: [sift, superpoint]
            properties:
              sift: {type: integer, minimum: 0}
              superpoint: {type: integer, minimum: 0}
      root: {type: string, minLength: 1}
      splits:
        type: object
        additionalProperties: false
        required: [train, val, test]
        properties:
          train: {$ref: "#/$defs/seq_list"}
          val: {$ref: "#/$defs/seq_list"}
          test: {$ref: "#/$defs/seq_list"}
      render: {$ref: "#/$defs/render"}
      trajectory_files:
        type: object
        additionalProperties: {type: string, minLength: 1}
  estimator:
    type: object
    additionalProperties: false
    required: [threshold_px, feature_threshold_px, confidence, max_iters]
    properties:
      threshold_px: {type: number, exclusiveMinimum: 0, maximum: 100}
      feature_threshold_px:          # per-feature overrides of threshold_px ({} = threshold_px for every feature)
        type: object
        additionalProperties: false
        properties:
          sift: {type: number, exclusiveMinimum: 0, maximum: 100}
          superpoint: {type: number, exclusiveMinimum: 0, maximum: 100}
      confidence: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1}
      max_iters: {type: integer, minimum: 1, maximum: 1000000}
  variant:
    type: object
    additionalProperties: false
    required: [features, pose, loss, init, end_to_end]
    properties:
      features: {type: string, enum: [sift, superpoint]}
      pose: {type: string, enum: [ransac, magsac, deepf]}
      loss: {type: string, enum: [none, f, pose]}
      init: {type: string, minLength: 1}
      end_to_end: {type: boolean}
      steps_fraction:
        description: share of pe.train.iterations this DeepF variant trains on the cache (absent = 1)
        type: number
        exclusiveMinimum: 0
        maximum: 10
      adapt_steps_fraction:
        description: share of e2e.adapt.iterations this end-to-end variant adapts DeepF to its fine-tuned SuperPoint's matches (absent = 1)
        type: number
        exclusiveMinimum: 0
        maximum: 10
      f_loss_weight:
        description: a pose-loss variant adds this times the F-loss (pe.f_loss) to its pose-loss, in every phase it trains (absent = 0, the pose-loss alone)
        type: number
        minimum: 0
        maximum: 100
  prob: {type: number, minimum: 0, maximum: 1}
  range_any:
    type: array
    items: {type: number}
    minItems: 2
    maxItems: 2
  detect:
    nms_radius: {type: integer, minimum: 0, maximum: 32}
    threshold: {type: number, minimum: 0, maximum: 1}
    border: {type: integer, minimum: 0, maximum: 64}
    top_k: {type: integer, minimum: 1, maximum: 100000}
  scale:
    description: frames are resized by this factor before the network sees them; keypoints stay in frame pixels
    type: number
    minimum: 0.25
    maximum: 8
  homography_override:
    description: entries of fe.homography that an FE stage replaces (the driving frames want milder warps than shapes)
    type: object
    additionalProperties: false
    properties:
      translation: {type: boolean}
      rotation: {type: boolean}
      scaling: {type: boolean}
      perspective: {type: boolean}
      n_scales: {type: integer, minimum: 1}
      n_angles: {type: integer, minimum: 1}
      scaling_amplitude: {type: number, minimum: 0, maximum: 1}
      perspective_amplitude_x: {type: number, minimum: 0, maximum: 1}
      perspective_amplitude_y: {type: number, minimum: 0, maximum: 1}
      patch_ratio: {type: number, exclusiveMinimum: 0, maximum: 1}
      max_angle: {type: number, minimum: 0, maximum: 3.1416}
      allow_artifacts: {type: boolean}
  photometric:
    type: object
    additionalProperties: false
    properties:
      random_order: {type: boolean}
      random_brightness:
        type: object
        additionalProperties: false
        properties: {prob: {$ref: "#/$defs/prob"}, max_abs_change: {type: number, minimum: 0, maximum: 1}}
      random_contrast:
        type: object
        additionalProperties: false
        properties: {prob: {$ref: "#/$defs/prob"}, strength_range: {$ref: "#/$defs/range_pos"}}
      additive_gaussian_noise:
        type: object
        additionalProperties: false
        properties: {prob: {$ref: "#/$defs/prob"}, stddev_range: {$ref: "#/$defs/range_pos"}}
      additive_speckle_noise:
        type: object
        additionalProperties: false
        properties: {prob: {$ref: "#/$defs/prob"}, prob_range: {$ref: "#/$defs/range_pos"}}
      additive_shade:
        type: object
        additionalProperties: false
        properties:
          prob: {$ref: "#/$defs/prob"}
          nb_ellipses: {type: integer, minimum: 0}
          transparency_range: {$ref: "#/$defs/range_any"}
          kernel_size_range: {$ref: "#/$defs/range_pos"}
      motion_blur:
        type: object
        additionalProperties: false
        properties: {prob: {$ref: "#/$defs/prob"}, max_kernel_size: {type: integer, minimum: 1}}
  fe:
    type: object
    additionalProperties: false
    required: [width, precision, shapes, homography, photometric, magicpoint, adaptation, superpoint, extract]
    properties:
      width: {type: number, exclusiveMinimum: 0, maximum: 4}
      precision: {type: string, enum: [auto, float32, bfloat16], description: "SuperPoint's convolutions in bfloat16 (auto: where the device multiplies bfloat16 natively)"}
      shapes:
        type: object
        additionalProperties: false
        required: [seed, image_size, n_per_primitive]
        properties:
          seed: {type: integer, minimum: 0}
          image_size: {type: array, items: {type: integer, minimum: 16, maximum: 2048}, minItems: 2, maxItems: 2}
          n_per_primitive:
            type: object
            additionalProperties: false
            required: [train, val, test]
            properties:
              train: {type: integer, minimum: 1}
              val: {type: integer, minimum: 1}
              test: {type: integer, minimum: 1}
      homography:
        allOf:
          - {$ref: "#/$defs/homography_override"}
          - required: [translation, rotation, scaling, perspective, n_scales, n_angles, scaling_amplitude, perspective_amplitude_x, perspective_amplitude_y, patch_ratio, max_angle, allow_artifacts]
      photometric: {$ref: "#/$defs/photometric"}
      magicpoint:
        type: object
        additionalProperties: false
        required: [iterations, batch_size, lr, seed, val_every, checkpoint_every, warp_probability, photometric_probability, max_grad_norm, nms_radius, threshold, border, top_k, match_px]
        properties:
          iterations: {type: integer, minimum: 1}
          batch_size: {type: integer, minimum: 1}
          lr: {type: number, exclusiveMinimum: 0, maximum: 1}
          seed: {type: integer, minimum: 0}
          val_every: {type: integer, minimum: 1}
          checkpoint_every: {type: integer, minimum: 1}
          warp_probability: {$ref: "#/$defs/prob"}
          photometric_probability: {$ref: "#/$defs/prob"}
          max_grad_norm: {type: number, exclusiveMinimum: 0}
          nms_radius: {$ref: "#/$defs/detect/nms_radius"}
          threshold: {$ref: "#/$defs/detect/threshold"}
          border: {$ref: "#/$defs/detect/border"}
          top_k: {$ref: "#/$defs/detect/top_k"}
          match_px: {type: number, exclusiveMinimum: 0}
      adaptation:
        type: object
        additionalProperties: false
        required: [domain, splits, frame_step, n_homographies, batch_size, scale, nms_radius, threshold, top_k, border]
        properties:
          scale: {$ref: "#/$defs/scale"}
          domain: {type: string}
          splits: {type: array, items: {type: string, enum: [train, val]}, minItems: 1, uniqueItems: true}
          frame_step: {type: integer, minimum: 1}
          n_homographies: {type: integer, minimum: 1, maximum: 1000}
          batch_size: {type: integer, minimum: 1}
          nms_radius: {$ref: "#/$defs/detect/nms_radius"}
          threshold: {$ref: "#/$defs/detect/threshold"}
          top_k: {$ref: "#/$defs/detect/top_k"}
          border: {$ref: "#/$defs/detect/border"}
          homography: {$ref: "#/$defs/homography_override"}
      superpoint:
        type: object
        additionalProperties: false
        required: [iterations, batch_size, lr, lr_schedule, seed, val_every, checkpoint_every, val_frames, select_by, photometric_probability, max_grad_norm, sigma_fe, lambda_desc, n_pos, n_neg, pos_margin, neg_margin, nms_radius, threshold, border, top_k, match_px, max_distance, scale]
        properties:
          scale: {$ref: "#/$defs/scale"}
          iterations: {type: integer, minimum: 1}
          batch_size: {type: integer, minimum: 1}
          lr: {type: number, exclusiveMinimum: 0, maximum: 1}
          lr_schedule: {$ref: "#/$defs/lr_schedule"}
          seed: {type: integer, minimum: 0}
          val_every: {type: integer, minimum: 1}
          checkpoint_every: {type: integer, minimum: 1}
          val_frames: {type: integer, minimum: 1}
          select_by:
            description: the validation metric that picks best.pt
            enum: [matching_accuracy, correct_matches]
          photometric_probability: {$ref: "#/$defs/prob"}
          max_grad_norm: {type: number, exclusiveMinimum: 0}
          sigma_fe: {type: number, minimum: 0, maximum: 10}
          lambda_desc: {type: number, minimum: 0}
          n_pos: {type: integer, minimum: 1}
          n_neg: {type: integer, minimum: 1}
          pos_margin: {type: number}
          neg_margin: {type: number}
          nms_radius: {$ref: "#/$defs/detect/nms_radius"}
          threshold: {$ref: "#/$defs/detect/threshold"}
          border: {$ref: "#/$defs/detect/border"}
          top_k: {$ref: "#/$defs/detect/top_k"}
          match_px: {type: number, exclusiveMinimum: 0}
          max_distance: {type: number, exclusiveMinimum: 0, maximum: 2}
          crop:
            description: training window (h, w) in pixels of the frame resized by fe.superpoint.scale; [] for the whole frame
            type: array
            items: {type: integer, minimum: 8, multipleOf: 8}
            anyOf: [{maxItems: 0}, {minItems: 2, maxItems: 2}]
          joint_batchnorm: {type: boolean, description: frames and warps in one forward pass (BatchNorm statistics over both)}
          homography: {$ref: "#/$defs/homography_override"}
          photometric: {$ref: "#/$defs/photometric"}
      extract:
        type: object
        additionalProperties: false
        required: [nms_radius, threshold, border, top_k, max_distance, softargmax, max_matches, scale, shifts]
        properties:
          scale: {$ref: "#/$defs/scale"}
          shifts:
            description: extra copies of each image shifted by (dy, dx) pixels at the extraction scale, whose heatmaps are averaged with its own
            type: array
            items:
              type: array
              items: {type: integer, minimum: 0, maximum: 7}
              minItems: 2
              maxItems: 2
          nms_radius: {$ref: "#/$defs/detect/nms_radius"}
          threshold: {$ref: "#/$defs/detect/threshold"}
          border: {$ref: "#/$defs/detect/border"}
          top_k: {$ref: "#/$defs/detect/top_k"}
          max_distance: {type: number, exclusiveMinimum: 0, maximum: 2}
          softargmax: {type: boolean}
          max_matches: {type: integer, minimum: 8, maximum: 100000}
  lr_schedule:
    description: constant, or cosine decay from lr to final_fraction * lr over the iterations
    type: object
    additionalProperties: false
    required: [kind, final_fraction]
    properties:
      kind: {type: string, enum: [constant, cosine]}
      final_fraction: {type: number, minimum: 0, maximum: 1}
  variant_list:
    type: array
    items: {type: string}
    uniqueItems: true
properties:
  profile: {type: string, pattern: "^[A-Za-z0-9_-]+$"}
  seeds:
    type: array
    items: {type: integer, minimum: 0}
    minItems: 1
    uniqueItems: true
  threads: {type: integer, minimum: 1, maximum: 256}
  domains:
    type: object
    minProperties: 1
    propertyNames: {pattern: "^[a-z0-9][a-z0-9_-]*$"}
    additionalProperties: {$ref: "#/$defs/domain"}
  fe: {$ref: "#/$defs/fe"}
  pe:
    type: object
    additionalProperties: false
    required: [domain, model, train, f_loss, pose_loss, inlier_loss]
    properties:
      domain: {type: string}
      model:
        type: object
        additionalProperties: false
        required: [width, passes, residual_clamp, score_input, residual_features, detach_passes]
        properties:
          width: {type: number, exclusiveMinimum: 0, maximum: 4}
          passes: {type: integer, minimum: 1, maximum: 20}
          residual_clamp: {type: number, exclusiveMinimum: 0}
          score_input: {type: boolean, description: feed each match's score to every pass}
          residual_features: {type: string, enum: [clamped, log], description: how passes 2..D see the residuals of the previous estimate}
          detach_passes: {type: boolean, description: each pass takes the previous estimate without a gradient through it}
      train:
        type: object
        additionalProperties: false
        required: [iterations, batch_size, lr, lr_schedule, seed, val_every, checkpoint_every, max_grad_norm, validate_start, publish, max_matches, stereo_pairs, motion_augment]
        properties:
          iterations: {type: integer, minimum: 1}
          batch_size: {type: integer, minimum: 1}
          lr: {type: number, exclusiveMinimum: 0, maximum: 1}
          lr_schedule: {$ref: "#/$defs/lr_schedule"}
          seed: {type: integer, minimum: 0}
          val_every: {type: integer, minimum: 1}
          checkpoint_every: {type: integer, minimum: 1}
          max_grad_norm: {type: number, exclusiveMinimum: 0}
          validate_start: {type: boolean}
          publish: {type: string, enum: [best, last, last_if_init], description: "best.pt holds the best validated step's weights, the last step's, or the last step's for a variant that starts from an init and the best validated step's otherwise"}
          max_matches:
            description: each training pair keeps a random this many of its valid matches per step (null = all of them)
            type: [integer, "null"]
            minimum: 8
          stereo_pairs:
            description: "which training phases draw the cache's stereo pairs (domains.<d>.stereo): none, adaptation (the end-to-end adaptations trained with the pose-loss, e2e.adapt), pose_loss (every phase trained with the pose-loss), or all; the others train on the consecutive-frame pairs alone. A train-split cache of the cache stage holds its stereo pairs only for pose_loss and all"
            type: string
            enum: [none, adaptation, pose_loss, all]
          motion_augment:
            description: virtual camera motions of the training pairs (deepfepe.train.motion_augment); probability and swap_probability 0 = off (the paper)
            type: object
            additionalProperties: false
            required: [probability, yaw_deg, pitch_deg, roll_deg, swap_probability, min_valid]
            properties:
              probability: {type: number, minimum: 0, maximum: 1, description: share of the training pairs turned by a common virtual camera rotation}
              yaw_deg: {type: number, minimum: 0, maximum: 90, description: the rotation's yaw is uniform in +- this}
              pitch_deg: {type: number, minimum: 0, maximum: 90}
              roll_deg: {type: number, minimum: 0, maximum: 180}
              swap_probability: {type: number, minimum: 0, maximum: 1, description: share of the training pairs whose two views are swapped}
              min_valid: {type: integer, minimum: 8, description: a pair left with fewer valid matches inside both images keeps its own motion}
      inlier_loss:
        description: binary cross-entropy of every pass's logits against true inliers, added to the variant's loss (0 = the paper)
        type: object
        additionalProperties: false
        required: [weight, threshold_px]
        properties:
          weight: {type: number, minimum: 0}
          threshold_px: {type: number, exclusiveMinimum: 0}
      f_loss:
        type: object
        additionalProperties: false
        required: [grid, clamp, coords, points, depth_range, depth_levels]
        properties:
          grid: {type: integer, minimum: 3, maximum: 100}
          clamp: {type: number, exclusiveMinimum: 0}
          coords: {type: string, enum: [normalized, pixel]}
          points: {type: string, enum: [lattice, depths]}
          depth_range: {type: array, items: {type: number, exclusiveMinimum: 0}, minItems: 2, maxItems: 2}
          depth_levels: {type: integer, minimum: 1, maximum: 20}
      pose_loss:
        type: object
        additionalProperties: false
        required: [c_r, c_t, lambda_rt, selection, schedule]
        properties:
          c_r: {type: number, exclusiveMinimum: 0}
          c_t: {type: number, exclusiveMinimum: 0}
          lambda_rt: {type: number, minimum: 0}
          selection: {type: string, enum: [closest_to_gt, cheirality]}
          schedule:
            description: clamps tightened from a step on (the reference's 3k / 6k schedule)
            type: array
            items:
              type: object
              additionalProperties: false
              required: [from_step, c_r, c_t]
              properties:
                from_step: {type: integer, minimum: 0}
                c_r: {type: number, exclusiveMinimum: 0}
                c_t: {type: number, exclusiveMinimum: 0}
  e2e:
    description: end-to-end fine-tuning of SuperPoint + DeepF (the *-end variants)
    type: object
    additionalProperties: false
    required: [train_fe, train_pe, softargmax, keypoint_loss, train, adapt]
    properties:
      train_fe: {type: boolean}
      train_pe: {type: boolean}
      softargmax: {type: boolean}
      keypoint_loss:
        description: mean true epipolar distance of the matched keypoints within threshold_px, added to the variant's loss (0 = the paper)
        type: object
        additionalProperties: false
        required: [weight, threshold_px]
        properties:
          weight: {type: number, minimum: 0}
          threshold_px: {type: number, exclusiveMinimum: 0}
      train:
        type: object
        additionalProperties: false
        required: [iterations, batch_size, lr, fe_lr_factor, lr_schedule, seed, val_every, checkpoint_every, max_grad_norm, validate_start]
        properties:
          iterations: {type: integer, minimum: 1}
          batch_size: {type: integer, minimum: 1}
          lr: {type: number, exclusiveMinimum: 0, maximum: 1}
          fe_lr_factor: {type: number, minimum: 0, maximum: 100}
          lr_schedule: {$ref: "#/$defs/lr_schedule"}
          seed: {type: integer, minimum: 0}
          val_every: {type: integer, minimum: 1}
          checkpoint_every: {type: integer, minimum: 1}
          max_grad_norm: {type: number, exclusiveMinimum: 0}
          validate_start: {type: boolean}
      adapt:
        description: DeepF continued on the fine-tuned SuperPoint's train / val caches after the image steps (0 = the paper)
        type: object
        additionalProperties: false
        required: [iterations, publish]
        properties:
          iterations: {type: integer, minimum: 0}
          publish: {type: string, enum: [last, better], description: "last: the adapted networks are published (the image steps and the adaptation publish their last steps); better: only where they validate better than the start, which is published otherwise"}
  features:
    type: object
    additionalProperties: false
    required: [sift]
    properties:
      sift:
        type: object
        additionalProperties: false
        required: [n_features, contrast_threshold, edge_threshold, sigma, ratio, max_matches]
        properties:
          n_features: {type: integer, minimum: 8, maximum: 100000}
          contrast_threshold: {type: number, minimum: 0, maximum: 1}
          edge_threshold: {type: number, exclusiveMinimum: 0}
          sigma: {type: number, exclusiveMinimum: 0}
          ratio: {type: number, exclusiveMinimum: 0, maximum: 1}
          max_matches: {type: integer, minimum: 8, maximum: 100000}
  estimators:
    type: object
    additionalProperties: false
    required: [ransac, magsac]
    properties:
      ransac: {$ref: "#/$defs/estimator"}
      magsac: {$ref: "#/$defs/estimator"}
  variants:
    type: object
    minProperties: 1
    propertyNames: {pattern: "^(Si|Sp)-[A-Za-z0-9-]+$"}
    additionalProperties: {$ref: "#/$defs/variant"}
  evaluation:
    type: object
    additionalProperties: false
    required: [domains, thresholds_deg, rotation_threshold_deg, translation_threshold_deg, failure_error_deg, epipolar_thresholds_px, vo, diagnose]
    properties:
      domains: {type: array, items: {type: string}, minItems: 1, uniqueItems: true}
      thresholds_deg: {type: array, items: {type: number, exclusiveMinimum: 0, maximum: 180}, minItems: 1, uniqueItems: true}
      rotation_threshold_deg: {type: number, exclusiveMinimum: 0, maximum: 180}
      translation_threshold_deg: {type: number, exclusiveMinimum: 0, maximum: 180}
      failure_error_deg: {type: number, exclusiveMinimum: 0, maximum: 180}
      epipolar_thresholds_px: {type: array, items: {type: number, exclusiveMinimum: 0}, minItems: 1, uniqueItems: true}
      vo:
        type: object
        additionalProperties: false
        required: [domain, lengths_m, step_frames, align]
        properties:
          domain: {type: string}
          lengths_m: {type: array, items: {type: number, exclusiveMinimum: 0}, minItems: 1, uniqueItems: true}
          step_frames: {type: integer, minimum: 1}
          align: {type: boolean}
      diagnose:
        description: the diagnose stage (does DeepF learn?)
        type: object
        additionalProperties: false
        required: [oracle_px, variants]
        properties:
          oracle_px: {type: number, exclusiveMinimum: 0, description: true inliers of the oracle weights, symmetric epipolar distance in pixels}
          variants: {type: array, items: {type: string}, uniqueItems: true, description: the DeepF variants diagnosed (those not in `variants` or not DeepF are left out)}
  report:
    type: object
    additionalProperties: false
    required: [source_domain, target_domain, tables, bootstrap]
    properties:
      source_domain: {type: string}
      target_domain: {type: string}
      bootstrap:
        type: object
        additionalProperties: false
        required: [resamples, seed]
        properties:
          resamples: {type: integer, minimum: 100, maximum: 100000}
          seed: {type: integer, minimum: 0}
      tables:
        type: object
        additionalProperties: false
        required: [learned, sift, vo, correspondences]
        properties:
          learned: {$ref: "#/$defs/variant_list"}
          sift: {$ref: "#/$defs/variant_list"}
          vo: {$ref: "#/$defs/variant_list"}
          correspondences: {$ref: "#/$defs/variant_list"}
