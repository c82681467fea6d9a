"""The synth-kitti renderer: driving trajectories, procedural street scenes and their textures,
rendered frame by frame into the KITTI odometry layout (the ``render`` stage)."""
