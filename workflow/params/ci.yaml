# `ci` profile: the whole DAG in minutes (tests, CI). Merged over params.yaml.
profile: ci
domains:
  synth-kitti:
    splits:
      train: ["00", "01"]
      val: ["04"]
      test: ["09", "10"]
    render:
      frames: {train: 20, val: 10, test: 70}
  synth-apollo:
    render:
      frames: {train: 0, val: 0, test: 30}
evaluation:
  vo:
    lengths_m: [10.0, 20.0, 30.0]
    step_frames: 5
  diagnose:
    variants: [Sp-Df-fp-end]       # one diagnosed variant exercises the stage and its summary section
fe:
  shapes:
    n_per_primitive: {train: 12, val: 2, test: 2}
  # MagicPoint and SuperPoint are the run's critical path (one after the other; every later job
  # waits on them). MagicPoint still detects nothing at its validation threshold after 300 steps,
  # and its labels then starve SuperPoint: 600 steps is what the pipeline test's matching check
  # (test_fe_pipeline.py) needs. SuperPoint clears that check after 80.
  magicpoint:
    iterations: 600
    batch_size: 8
    val_every: 300
    checkpoint_every: 100
  adaptation:
    n_homographies: 3
  superpoint:
    iterations: 80
    val_every: 40
    checkpoint_every: 40
    val_frames: 4
  extract:
    scale: 1.0                     # the default 2x costs ~3x per SuperPoint pass (caches, fine-tuning)
estimators:
  ransac:
    max_iters: 2000                # the tests check the mechanics, not the baseline's last digit
pe:
  train:
    iterations: 20
    batch_size: 4
    val_every: 10
    checkpoint_every: 10
    validate_start: false          # 20 steps rarely beat the start; the tests check the fine-tuned models
e2e:
  train:
    iterations: 6
    batch_size: 2
    val_every: 3
    checkpoint_every: 3
    validate_start: false          # 6 steps rarely beat the start; the tests check the fine-tuned export
  adapt: {iterations: 10}         # the DeepF adaptation runs, on caches of the fine-tuned SuperPoint
