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
fe:
  shapes:
    n_per_primitive: {train: 12, val: 2, test: 2}
  magicpoint:                      # enough training for the pipeline test's matching check (about a minute)
    iterations: 600
    batch_size: 8
    val_every: 300
    checkpoint_every: 100
  adaptation:
    n_homographies: 3
  superpoint:
    iterations: 150
    val_every: 75
    checkpoint_every: 75
    val_frames: 4
pe:
  train:
    iterations: 20
    batch_size: 4
    val_every: 10
    checkpoint_every: 10
e2e:
  train:
    iterations: 6
    batch_size: 2
    val_every: 3
    checkpoint_every: 3
    validate_start: false          # 6 steps rarely beat the start; the tests check the fine-tuned export
