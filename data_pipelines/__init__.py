"""Datasets and input pipelines of ed_jax.

Importing the package registers the TFDS builders (`synthetic_roads`, `kitti_eigen`, `ddad`),
so that `tfds.data_source(name, split=..., data_dir=...)` and `tfds.builder(name)` find them.
"""

from data_pipelines.ddad import builder as ddad_builder  # noqa: F401  (registers the builder)
from data_pipelines.kitti import eigen as kitti_eigen  # noqa: F401  (registers the builder)
from data_pipelines.synthetic import roads as synthetic_roads  # noqa: F401  (registers it)
