# JSON Schema (draft 2020-12) of the merged parameters (params.yaml + overlays).
# Every object is closed (additionalProperties: false) so a misspelt key stops the run.
# Cross-field rules that a schema cannot say (sorted thresholds, known variant names, image size
# divisible by 8, ...) are checked by deepfepe.config.validate after this schema.
$schema: "https://json-schema.org/draft/2020-12/schema"
title: deepfepe parameters
type: object
additionalProperties: false
required: [profile, seeds, threads, domains, features, estimators, variants, evaluation, report]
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
    required: [threshold_px, confidence, max_iters]
    properties:
      threshold_px: {type: number, exclusiveMinimum: 0, maximum: 100}
      confidence: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1}
      max_iters: {type: integer, minimum: 1, maximum: 1000000}
  variant:
    type: object
    additionalProperties: false
    required: [features, pose, loss, init, end_to_end]
    properties:
      features: {type: string, enum: [sift]}
      pose: {type: string, enum: [ransac, magsac]}
      loss: {type: string, enum: [none]}
      init: {type: string, minLength: 1}
      end_to_end: {type: boolean}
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
    required: [domains, thresholds_deg, rotation_threshold_deg, translation_threshold_deg, failure_error_deg, epipolar_thresholds_px, vo]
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
  report:
    type: object
    additionalProperties: false
    required: [source_domain, target_domain, tables]
    properties:
      source_domain: {type: string}
      target_domain: {type: string}
      tables:
        type: object
        additionalProperties: false
        required: [learned, sift, vo, correspondences]
        properties:
          learned: {$ref: "#/$defs/variant_list"}
          sift: {$ref: "#/$defs/variant_list"}
          vo: {$ref: "#/$defs/variant_list"}
          correspondences: {$ref: "#/$defs/variant_list"}
