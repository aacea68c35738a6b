"""KITTI: the Eigen-split TFDS builder, the manual-download layout and its check, the source."""
