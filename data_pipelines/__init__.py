"""Datasets and input pipelines of ed_jax.

Importing the package registers the TFDS builders (`synthetic_roads`, `kitti_eigen`), so that
`tfds.data_source(name, split=..., data_dir=...)` finds them.
"""

from data_pipelines import (
    kitti_eigen,  # noqa: F401, E402  (registers the builder)
    synthetic_roads,  # noqa: F401  (registers the builder)
)
