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
  magicpoint:
    iterations: 30
    batch_size: 8
    val_every: 15
    checkpoint_every: 10
  adaptation:
    n_homographies: 3
  superpoint:
    iterations: 12
    val_every: 6
    checkpoint_every: 6
    val_frames: 4
