"""TFDS builder `synthetic_roads`: array_record without TensorFlow, same bytes as the generator."""

import numpy as np
import tensorflow_datasets as tfds

import data_pipelines  # noqa: F401  (registers the builders)
from data_pipelines.input_pipeline import make_input_pipeline
from data_pipelines.synthetic.examples import generate_example
from data_pipelines.synthetic.roads import SyntheticRoads
from data_pipelines.synthetic.scene import SceneConfig


def test_data_source_builds_and_reads_the_tiny_config(tmp_path):
    source = tfds.data_source("synthetic_roads/tiny", split="test_shifted", data_dir=tmp_path)
    assert len(source) == 4
    version = str(SyntheticRoads.VERSION)
    assert list((tmp_path / "synthetic_roads" / "tiny" / version).glob("*.array_record*"))
    stored = source[2]
    assert stored["index"] == 2
    fresh = generate_example(2, split="test_shifted", config=SceneConfig(image_size=(48, 160)))
    for key in ("image", "depth", "sparse_depth", "labels", "instances", "K", "plane_normal"):
        np.testing.assert_array_equal(stored[key], fresh[key], err_msg=key)
    assert stored["image"].dtype == np.uint8  # decoded PNG, RGB order
    assert stored["embodied_depth"].shape == (48, 160) and np.all(stored["embodied_depth"] > 0)
    assert stored["caption"].decode().startswith("A ")
    np.testing.assert_allclose(
        np.asarray(stored["objects"]["position"]), fresh["objects"]["position"]
    )
    from data_pipelines.input_pipeline import normalize_example

    normalized = normalize_example(stored)
    assert normalized["objects"]["size"].shape == fresh["objects"]["size"].shape
    assert normalized["caption"] == stored["caption"].decode()
    batch = next(make_input_pipeline(source, batch_size=2, seed=0, train=True))
    assert batch["image"].shape == (2, 48, 160, 3)
    assert batch["caption"].shape == (2,) and isinstance(batch["caption"][0], str)
    assert batch["plane_offset"].shape == (2,)
