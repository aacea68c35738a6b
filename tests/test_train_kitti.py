"""Training and evaluating on KITTI Eigen: a miniature ``kitti_eigen`` TFDS data set built from the
real sample frames (``../shared/data/kitti_samples``), the tiny model at 32×64 for 3 steps."""

import json
import math
import shutil

import jax.numpy as jnp
import numpy as np
import pytest
import tensorflow_datasets as tfds

import data_pipelines  # noqa: F401  (registers the builders)
from data_pipelines.input_pipeline import normalize_example
from data_pipelines.kitti.eigen import KittiEigenConfig
from data_pipelines.sources import open_source
from experiments.configs import get_config
from tests.helpers import make_manual_dir, require_shared

STEPS = 3


@pytest.fixture(scope="module")
def kitti_data(tmp_path_factory):
    """TFDS data dir with ``kitti_eigen/mini_text`` (labels, captions, embodied depth, depth text;
    the 4 miniature frames as train and test) and ``kitti_eigen/mini_plain`` (no derived fields)."""
    samples = require_shared("data", "kitti_samples")
    tmp = tmp_path_factory.mktemp("kitti")
    root, split_file = make_manual_dir(samples, tmp)
    data_dir = tmp / "tfds"
    download = tfds.download.DownloadConfig(manual_dir=str(root))
    with_text = KittiEigenConfig(
        name="mini_text",
        split_files={"train": str(split_file), "test": str(split_file)},
        with_labels=True,
        captions="captioner",
        with_derived=True,
    )
    plain_split = tmp / "one.txt"
    plain_split.write_text(split_file.read_text().splitlines()[0])
    plain = KittiEigenConfig(name="mini_plain", split_files={"test": str(plain_split)})
    for config in (with_text, plain):
        builder = tfds.builder("kitti_eigen", config=config, data_dir=data_dir)
        builder.download_and_prepare(download_config=download)
    return data_dir


def _config(data_dir, cache_dir, **extra):
    overrides = {
        "data.dataset": "kitti_eigen",
        "data.eval_protocol": "kitti_eigen_garg_full",
        "data.tfds_config": "mini_text",
        "data.data_dir": str(data_dir),
        "data.cache_dir": str(cache_dir),
        "total_steps": STEPS,
        "checkpoint_every": 1,
        "batch_size": 2,
        "num_devices": 1,
        "p_text": 0.5,
    }
    return get_config("tiny", {**overrides, **extra})


@pytest.fixture(scope="module")
def trained(kitti_data, tmp_path_factory):
    """(config, workdir, run_experiment output) of one uninterrupted 3-step run."""
    from ed_jax.experiment.run import run_experiment

    base = tmp_path_factory.mktemp("kitti_run")
    config = _config(kitti_data, base / "cache")
    workdir = base / "run"
    out = run_experiment(config, workdir, open_source(config), progress=False, log=lambda _: None)
    return config, workdir, out


def test_training_writes_finite_metrics_with_the_kitti_protocol(trained):
    config, workdir, out = trained
    assert set(out) >= {"config", "train", "test"} and "test_shifted" not in out
    rows = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
    train_rows = [r for r in rows if "train/steps_per_second" in r]
    assert [r["step"] for r in train_rows] == [1, 2, 3]
    for row in train_rows:
        losses = [v for k, v in row.items() if k.endswith("_loss")]
        assert len(losses) == 1 and math.isfinite(losses[0]) and losses[0] > 0
    test_row = [r for r in rows if "test/abs_rel" in r]
    assert len(test_row) == 1 and test_row[0]["step"] == STEPS

    final = json.loads((workdir / "final_metrics.json").read_text())
    test = final["test"]
    assert test["protocol"]["name"] == "kitti_eigen_garg_full"
    assert test["protocol"]["garg_variant"] == "full" and test["protocol"]["crop"] == "garg"
    assert test["dataset"] == "kitti_eigen" and test["tfds_split"] == "kitti_eigen/mini_text:test"
    # Only frame 0 carries (stand-in) annotated ground truth; the raw scans are not scored.
    assert test["num_images"] == 1
    assert test["ground_truth"] == {
        "source": "annotated",
        "scored": 1,
        "not_scored": 3,
        "resolution": "full (prediction resized to the KB crop, pasted into the frame)",
    }
    assert test["input"]["image_size"] == [32, 64]
    metrics = test["metrics"]
    assert all(math.isfinite(v) for v in metrics.values())
    # 3 steps of a tiny model: poor but real numbers inside the metrics' ranges.
    assert 0 < metrics["abs_rel"] < 10 and 0 < metrics["rmse"] < 80 and 0 <= metrics["d1"] <= 1
    assert test_row[0]["test/abs_rel"] == metrics["abs_rel"]
    assert (workdir / "figures" / "test.png").is_file()
    # The checkpoint holds the grain iterator's position: 3 batches read.
    assert _data_state(workdir, STEPS) == {
        "pipeline": {"next_index": STEPS},
        "seed": config.seed,
        "num_examples": 4,
    }


def _data_state(workdir, step):
    # orbax's JsonSave item "data" (the iterator state train_loop saves) is one JSON file.
    return json.loads((workdir / "checkpoints" / str(step) / "data" / "metadata").read_text())


def test_iterator_state_round_trip_gives_the_same_next_batches(trained):
    from data_pipelines.kitti import source as kitti_source
    from ed_jax.text.featurizer import make_featurizer

    config, _, _ = trained
    split = kitti_source.KittiSource(config).split("train", make_featurizer(config))
    assert split.text_features.shape == (4, 1024) and len(split.texts) == 4

    def batches():
        return kitti_source.make_train_batches(
            split, model_config=config.model, batch_size=2, seed=config.seed
        )

    first = batches()
    head = [next(first) for _ in range(3)]
    batch = head[0]
    assert batch["image"].shape == (2, 32, 64, 3) and batch["image"].dtype == np.float32
    assert batch["depth"].shape == (2, 32, 64) and batch["embodied_depth"].shape == (2, 32, 64)
    assert batch["text_feature"].shape == (2, 1024)
    assert (batch["depth"] > 0).mean() > 0.05 and np.all(batch["embodied_depth"] > 0)
    state = json.loads(json.dumps(first.get_state()))
    assert state["seed"] == config.seed and state["num_examples"] == 4
    expected = [next(first) for _ in range(4)]  # crosses two epoch boundaries
    resumed = batches()
    resumed.set_state(state)
    for want, got in zip(expected, [next(resumed) for _ in range(4)], strict=True):
        assert set(want) == set(got)
        for key in want:
            np.testing.assert_array_equal(want[key], got[key])
    # The stream is not constant: batches 4 and 5 are the two halves of one epoch (disjoint
    # examples, told apart by their text features), so equal batches mean the same examples.
    assert not np.array_equal(expected[1]["text_feature"], expected[2]["text_feature"])
    with pytest.raises(ValueError, match="cannot resume seed 0 over 5 examples"):
        kitti_source.KittiBatches(first.pipeline, seed=0, num_examples=5).set_state(state)


def test_resumed_run_continues_exactly(trained, tmp_path):
    from ed_jax.experiment.run import run_experiment

    config, workdir, _ = trained
    copy = tmp_path / "resumed"
    shutil.copytree(workdir, copy)
    # As if killed right after step 2's checkpoint: step 3 and the evaluation never happened.
    shutil.rmtree(copy / "checkpoints" / str(STEPS))
    (copy / "final_metrics.json").unlink()
    resumed = run_experiment(
        config,
        copy,
        open_source(config),
        eval_splits=(),
        progress=False,
        figures=False,
        log=lambda _: None,
    )
    assert resumed["train"]["resumed_from"] == STEPS - 1 and resumed["train"]["steps_run"] == 1
    assert _data_state(copy, STEPS) == _data_state(workdir, STEPS)

    def step_row(path, step):
        for line in (path / "metrics.jsonl").read_text().splitlines():
            row = json.loads(line)
            if row["step"] == step and "train/steps_per_second" in row:
                return {k: v for k, v in row.items() if k != "train/steps_per_second"}
        raise AssertionError(f"no train row of step {step} in {path}")

    # Step 3's loss and gradient norm need step 3's batch (same examples, same flips and
    # colour draws) and the state after step 2: both must match bit for bit.
    assert step_row(copy, STEPS) == step_row(workdir, STEPS)
    assert step_row(copy, STEPS - 1) == step_row(workdir, STEPS - 1)  # kept, not rerun


def test_evaluate_cli_scores_the_kitti_test_split(trained, tmp_path, capsys):
    from experiments import evaluate

    config, workdir, out = trained
    path = tmp_path / "metrics.json"
    assert evaluate.main(["--workdir", str(workdir), "--out", str(path)]) == 0
    result = json.loads(path.read_text())
    assert result["split"] == "test" and result["step"] == STEPS
    assert result["protocol"] == out["test"]["protocol"]
    assert result["metrics"] == out["test"]["metrics"]
    assert "kitti_eigen_garg_full" in capsys.readouterr().out
    with pytest.raises(ValueError, match="'test_shifted' is not a split of kitti_eigen"):
        evaluate.main(["--workdir", str(workdir), "--split", "test_shifted", "--out", str(path)])
    with pytest.raises(ValueError, match="--dataset synthetic does not match the run"):
        evaluate.main(["--workdir", str(workdir), "--dataset", "synthetic", "--out", str(path)])


def test_clear_errors_before_training(kitti_data, tmp_path):
    from ed_jax.experiment.run import run_experiment

    workdir = tmp_path / "run"
    plain = _config(kitti_data, tmp_path, **{"data.tfds_config": "mini_plain"})
    with pytest.raises(ValueError) as error:
        run_experiment(plain, workdir, open_source(plain), progress=False, log=lambda _: None)
    message = str(error.value)
    assert (
        "kitti_eigen/mini_plain lacks the field(s) ['labels', 'caption', 'depth_text']" in message
    )
    assert "with_labels=True" in message and "captions='captioner'" in message
    assert message.count("lacks") == 1  # one error for every missing field
    # Table 6 row 1 (no embodied depth, no text) reads nothing beyond image and depth.
    from data_pipelines.kitti import source as kitti_source

    row1 = _config(
        kitti_data,
        tmp_path,
        **{
            "data.tfds_config": "mini_plain",
            "model.use_esd": False,
            "model.use_eff": False,
            "model.use_td": False,
            "model.use_dd": False,
        },
    )
    kitti_source.check_dataset(row1.data, row1.model, ("test",))
    with pytest.raises(ValueError, match="test_shifted exists only for synthetic_roads"):
        run_experiment(
            _config(kitti_data, tmp_path),
            workdir,
            open_source(_config(kitti_data, tmp_path)),
            eval_splits=("test", "test_shifted"),
            progress=False,
            log=lambda _: None,
        )
    with pytest.raises(ValueError, match="no data set kitti_eigen/nowhere"):
        run_experiment(
            _config(kitti_data, tmp_path, **{"data.tfds_config": "nowhere"}),
            workdir,
            open_source(_config(kitti_data, tmp_path, **{"data.tfds_config": "nowhere"})),
            progress=False,
            log=lambda _: None,
        )
    assert not workdir.exists()  # nothing was written for a run that could not start
    with pytest.raises(ValueError, match="eval_protocol must be a KITTI protocol"):
        get_config("tiny", {"data.dataset": "kitti_eigen"})


def test_input_resizing_keeps_depths_and_the_camera_consistent():
    from data_pipelines.kitti import source as kitti_source
    from ed_jax.geometry import resize_intrinsics

    depth = np.zeros((4, 6), np.float32)
    depth[0, 0], depth[1, 1], depth[3, 5] = 10.0, 20.0, 7.0  # sparse, like projected LiDAR
    small = kitti_source.resize_sparse_depth(depth, (2, 3))
    # Each 2×2 cell: the mean of its valid points only (zeros are missing, not near).
    np.testing.assert_array_equal(small, [[15.0, 0.0, 0.0], [0.0, 0.0, 7.0]])
    K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]], np.float32)
    # A NumPy K stays NumPy (data threads stay off the JAX runtime) and agrees with JAX's.
    as_numpy = resize_intrinsics(K, (352, 1216), (32, 64))
    assert isinstance(as_numpy, np.ndarray) and as_numpy.dtype == np.float32
    np.testing.assert_allclose(
        as_numpy, np.asarray(resize_intrinsics(jnp.asarray(K), (352, 1216), (32, 64))), rtol=1e-6
    )


def test_rerunning_a_finished_run_reuses_its_results(trained, tmp_path, monkeypatch):
    from ed_jax.experiment import run as train

    config, workdir, out = trained
    copy = tmp_path / "finished"
    shutil.copytree(workdir, copy)
    metrics_lines = (copy / "metrics.jsonl").read_text()

    class Rebuilt(Exception):
        pass

    def no_run(_):
        raise Rebuilt  # building the model means the run was not recognised as finished

    monkeypatch.setattr(train, "Run", no_run)
    again = train.run_experiment(
        config, copy, open_source(config), progress=False, log=lambda _: None
    )
    stored = json.loads((workdir / "final_metrics.json").read_text())
    assert stored["data_version"] == "kitti_eigen/mini_text:1.1.0"
    # The stored results, with the figures' paths in the directory as named now (a copy).
    assert again == {**stored, "figures": [str(copy / "figures" / "test.png")]}
    assert again["test"]["metrics"] == out["test"]["metrics"]
    assert (copy / "metrics.jsonl").read_text() == metrics_lines  # nothing appended
    with pytest.raises(Rebuilt):  # --reevaluate
        train.run_experiment(
            config, copy, open_source(config), reuse_finished=False, log=lambda _: None
        )
    with pytest.raises(Rebuilt):  # scored on another version of the data
        path = copy / "final_metrics.json"
        path.write_text(json.dumps({**stored, "data_version": "kitti_eigen/mini_text:1.0.0"}))
        train.run_experiment(config, copy, open_source(config), progress=False, log=lambda _: None)
    (copy / "final_metrics.json").write_text(json.dumps(stored))

    # Anything missing sends it down the full path again: a figure, a split, a whole file.
    (copy / "figures" / "test.png").unlink()
    with pytest.raises(Rebuilt):
        train.run_experiment(config, copy, open_source(config), progress=False, log=lambda _: None)
    train.run_experiment(
        config, copy, open_source(config), progress=False, figures=False, log=lambda _: None
    )
    with pytest.raises(Rebuilt):
        train.run_experiment(
            config,
            copy,
            open_source(config),
            eval_splits=("test", "train"),
            progress=False,
            log=lambda _: None,
        )
    (copy / "final_metrics.json").write_text('{"config": ')  # as if killed mid-write
    with pytest.raises(Rebuilt):
        train.run_experiment(
            config, copy, open_source(config), figures=False, progress=False, log=lambda _: None
        )


def test_a_data_set_built_by_another_version_is_not_read(kitti_data, tmp_path):
    from data_pipelines.kitti import source as kitti_source

    # As if built by an ed_jax before the current KittiEigen.VERSION (its dataset_info.json
    # names the version; tfds would open such a custom configuration at that version).
    old = tmp_path / "tfds" / "kitti_eigen" / "mini_plain" / "1.0.0"
    shutil.copytree(kitti_data / "kitti_eigen" / "mini_plain" / "1.1.0", old)
    info = old / "dataset_info.json"
    info.write_text(info.read_text().replace('"version": "1.1.0"', '"version": "1.0.0"'))
    with pytest.raises(ValueError, match=r"built at version\(s\) \['1\.0\.0'\]; this ed_jax reads"):
        kitti_source.open_builder(str(tmp_path / "tfds"), "mini_plain")
    assert kitti_source.open_builder(str(kitti_data), "mini_plain").version == "1.1.0"


def test_a_kitti_frame_gives_the_same_inputs_in_training_and_in_predict(kitti_data, tmp_path):
    """One model-inputs function: the training pipeline (TFDS example → KittiExamples) and
    `ed_jax.predict` (image file, calibration folder, label PNG) give the network the same
    image, K and embodied depth for a real KITTI frame."""
    from data_pipelines.kitti.source import KittiExamples, KittiSource
    from ed_jax.predict import frame_inputs, read_frame

    samples = require_shared("data", "kitti_samples")
    # Row 3 (embodied depth and fusion, no text): the inputs are image, K, embodied depth.
    config = _config(kitti_data, tmp_path, **{"model.use_td": False, "model.use_dd": False})
    split = KittiSource(config).split("test", featurizer=None)
    examples = KittiExamples(split, config.model)
    compared = 0
    for index, relative in enumerate(split.image_paths):  # Eigen-list paths of raw frames
        trained = examples[index]
        frame = read_frame(
            samples / "raw" / relative,
            samples / "raw" / relative.split("/")[0],  # the date folder's calibration
            labels=samples / "labels_espnetv2" / "raw" / relative,
        )
        predicted = frame_inputs(frame, config)
        np.testing.assert_array_equal(trained["image"], predicted["image"])
        np.testing.assert_allclose(trained["K"], predicted["K"], rtol=1e-6)
        np.testing.assert_array_equal(trained["embodied_depth"], predicted["embodied_depth"])
        assert trained["embodied_depth"].shape == tuple(config.model.image_size)
        assert (trained["embodied_depth"] > 0).all()
        compared += 1
    assert compared >= 3

    # With depth sentences (DD), the text is the same too: they describe the embodied depth the
    # network sees, computed at the model's input size in training and in predict.
    from ed_jax.text.featurizer import make_featurizer

    config = _config(kitti_data, tmp_path / "text", **{"model.use_td": False})
    featurizer = make_featurizer(config)
    split = KittiSource(config).split("test", featurizer)
    for index, relative in enumerate(split.image_paths):
        frame = read_frame(
            samples / "raw" / relative,
            samples / "raw" / relative.split("/")[0],
            labels=samples / "labels_espnetv2" / "raw" / relative,
        )
        predicted = frame_inputs(frame, config, tokenizer=featurizer.tokenizer)
        assert predicted["text"] and split.texts[index] == predicted["text"]


@pytest.fixture(scope="module")
def text_split(kitti_data, tmp_path_factory):
    """(config, featurizer, train split) of the full model (TD + DD) at 96×320, where the real
    frames' captions name objects on either side."""
    from data_pipelines.kitti.source import KittiSource
    from ed_jax.text.featurizer import make_featurizer

    config = _config(
        kitti_data, tmp_path_factory.mktemp("flip_cache"), **{"model.image_size": (96, 320)}
    )
    featurizer = make_featurizer(config)
    return config, featurizer, KittiSource(config).split("train", featurizer)


def test_a_flipped_kitti_frame_has_the_caption_of_its_flipped_labels(text_split):
    """The text of each mirrored real frame is rebuilt from the mirrored labels: its caption is
    the captioner's on the flipped label map (so "on the left" became "on the right"), and its
    depth sentences, which name no side, are the frame's own."""
    from ed_jax.model_inputs import model_inputs, scene_text
    from ed_jax.text.captions import SceneCaptioner, mirror_caption
    from ed_jax.text.featurizer import combined_texts

    config, featurizer, split = text_split
    captioner = SceneCaptioner()
    sides = 0
    for index in range(len(split)):
        example = normalize_example(dict(split.source[index]))
        labels = example["labels"]  # the stored full-frame labels the builder captioned
        # A data set opened under a custom config name keeps its stored captions: the
        # built-in captioner's on the full frame here.
        assert example["caption"] == captioner.caption(labels)
        flipped_caption = captioner.caption(labels[:, ::-1])
        inputs = model_inputs(
            example["image"],
            example["K"],
            example["plane_normal"],
            example["plane_offset"],
            labels,
            config.model,
            crop="kb",
        )
        # The depth sentences of the mirrored model input (mirrored labels and embodied
        # depth, as the pipeline's flip mirrors them) are the frame's own: no side in them.
        mirrored = scene_text(inputs["embodied_depth"][:, ::-1], inputs["labels"][:, ::-1])
        assert mirrored["depth_text"] == inputs["depth_text"]
        expected = combined_texts(
            {"caption": [flipped_caption], "depth_text": [inputs["depth_text"]]},
            use_caption=True,
            use_depth=True,
            tokenizer=featurizer.tokenizer,
        )[0]
        assert split.texts_flipped[index] == expected
        if flipped_caption != example["caption"]:
            sides += 1
            assert split.texts_flipped[index] != split.texts[index]
            # The same words as swapping left and right, but rebuilt (phrase order, thirds).
            assert sorted(mirror_caption(example["caption"]).split()) == sorted(
                flipped_caption.split()
            )
    assert sides >= 2  # the test has teeth: real frames have objects on one side


def test_the_pipelines_flipped_kitti_example_carries_the_flipped_text_feature(text_split):
    """Through the training pipeline, an example shown mirrored carries the feature of the
    mirrored text, computed here independently with the frozen encoder; one shown as is, its
    own."""
    from data_pipelines.augment import to_float_image
    from data_pipelines.input_pipeline import make_input_pipeline
    from data_pipelines.kitti.source import KittiExamples
    from ed_jax.text.text_features import encode_texts

    config, featurizer, split = text_split
    examples = KittiExamples(split, config.model)
    items = [examples[i] for i in range(len(examples))]
    own = encode_texts(featurizer.encoder, featurizer.tokenizer, split.texts)
    mirrored = encode_texts(featurizer.encoder, featurizer.tokenizer, split.texts_flipped)
    assert np.abs(own - mirrored).max() > 1e-3  # the two texts give different features
    pipeline = make_input_pipeline(
        examples,
        batch_size=1,
        seed=3,
        train=True,
        color=False,
        keys=("image", "text_feature"),
        num_epochs=4,
        num_threads=0,
    )
    seen = {"as_is": 0, "mirrored": 0}
    for batch in pipeline:
        image = batch["image"][0]
        for index, item in enumerate(items):
            original = to_float_image(item["image"])
            if np.array_equal(image, original):
                kind, expected = "as_is", own[index]
            elif np.array_equal(image, original[:, ::-1]):
                kind, expected = "mirrored", mirrored[index]
            else:
                continue
            np.testing.assert_allclose(batch["text_feature"][0], expected, rtol=1e-5, atol=1e-6)
            seen[kind] += 1
            break
        else:
            raise AssertionError("a batch image matches no example, as is or mirrored")
    assert seen["as_is"] >= 2 and seen["mirrored"] >= 2 and sum(seen.values()) == 16
    # A source whose text feature has no mirrored counterpart cannot be flipped silently.
    no_mirror = [{k: v for k, v in item.items() if k != "text_feature_flipped"} for item in items]
    with pytest.raises(ValueError, match="no 'text_feature_flipped'"):
        for _ in make_input_pipeline(
            no_mirror,
            batch_size=1,
            seed=3,
            train=True,
            keys=("image", "text_feature"),
            num_epochs=4,
            num_threads=0,
        ):
            pass


def test_a_flip_swaps_each_field_with_its_mirrored_counterpart_and_a_random_crop_refuses_text():
    """`horizontal_flip` swaps ``<key>_flipped`` with ``<key>`` (so flipping twice is the
    identity), and a random training crop, which can cut named objects out, refuses text."""
    from data_pipelines import augment
    from data_pipelines.input_pipeline import make_input_pipeline

    image = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    example = {
        "image": image,
        "text_feature": np.zeros(4, np.float32),
        "text_feature_flipped": np.ones(4, np.float32),
        "caption": "a car on the left.",
        "caption_flipped": "a car on the right.",
        "lonely_flipped": np.full(4, 7.0),  # no counterpart: left as it is
    }
    flipped = augment.horizontal_flip(example)
    np.testing.assert_array_equal(flipped["image"], image[:, ::-1])
    np.testing.assert_array_equal(flipped["text_feature"], example["text_feature_flipped"])
    np.testing.assert_array_equal(flipped["text_feature_flipped"], example["text_feature"])
    assert flipped["caption"] == "a car on the right." and "lonely" not in flipped
    np.testing.assert_array_equal(flipped["lonely_flipped"], example["lonely_flipped"])
    again = augment.horizontal_flip(flipped)
    assert again["caption"] == example["caption"]
    np.testing.assert_array_equal(again["text_feature"], example["text_feature"])
    with pytest.raises(ValueError, match="random crop can cut out the objects"):
        make_input_pipeline(
            [example],
            batch_size=1,
            seed=0,
            train=True,
            crop="random",
            crop_size=(2, 2),
            keys=("image", "text_feature"),
        )
    # Evaluation's centre crop and a crop without text are accepted.
    make_input_pipeline(
        [example],
        batch_size=1,
        seed=0,
        train=False,
        crop="random",
        crop_size=(2, 2),
        keys=("image", "text_feature"),
    )
    make_input_pipeline(
        [example], batch_size=1, seed=0, train=True, crop="random", crop_size=(2, 2)
    )
