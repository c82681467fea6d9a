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
