# Real data: KITTI odometry (and ApolloScape converted to the KITTI layout) already on disk.
# Use after a profile, e.g.
#   snakemake -c8 reports/tables.tex --configfile workflow/params/paper.yaml workflow/params/real-kitti.yaml
# Edit the two roots to where the datasets live. The rendered domains stay defined but unused:
# every stage reads KITTI or ApolloScape, the learned models included (SuperPoint's homography
# adaptation, DeepF and end-to-end training and their checkpoint selection run on KITTI's train and
# val sequences).
domains:
  kitti:
    source: disk
    root: /data/kitti/odometry/dataset       # holds sequences/ and poses/
    splits:
      train: ["00", "01", "02", "03", "04", "05", "06", "07"]
      val: ["08"]
      test: ["09", "10"]
    # None, as in the paper. `splits: [train]` adds KITTI's stereo pairs (the right colour camera,
    # image_3, at calib.txt's P3) to the train split, as params.yaml does for the rendered domain;
    # pe.train.stereo_pairs decides which phases train on them (params.yaml: the pose-loss phases,
    # the SuperPoint ones on every 16th frame's and the end-to-end adaptations on every 4th).
    stereo: {splits: [], frame_step: 4, cache_frame_step: {sift: 0, superpoint: 16}}
  apollo:
    source: disk
    root: /data/apolloscape/kitti-layout
    splits:
      train: []
      val: []
      test: ["00"]
    stereo: {splits: [], frame_step: 4, cache_frame_step: {sift: 0, superpoint: 0}}
report:
  source_domain: kitti
  target_domain: apollo
evaluation:
  domains: [kitti, apollo]
  vo:
    domain: kitti
fe:
  adaptation:
    domain: kitti         # SuperPoint's pseudo-labels from KITTI's train (and val) frames
pe:
  domain: kitti           # DeepF and the end-to-end variants train on KITTI's train split, validate on val
