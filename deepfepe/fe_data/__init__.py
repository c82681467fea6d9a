"""Training data for feature extraction: the synthetic-shapes dataset (primitives and its HDF5
writer), random homographies (adaptation and pair warps) and photometric augmentation."""
