"""Image sequences on disk in the KITTI odometry layout: frames, calibration and times
(:mod:`.kitti`), pose files (:mod:`.kitti_poses`), and the ApolloScape converter into that layout."""
