"""Trained text encoders (issue 18 item 5): a pooled token embedding and the fine-tuned
``tiny`` encoder join the text step's group, read cached token ids, and learn."""

import numpy as np
import pytest
from flax import nnx

from data_pipelines import augment
from ed_jax.errors import InputError
from ed_jax.experiment.run import Run
from ed_jax.models import model_config
from ed_jax.text.featurizer import TextFeaturizer, make_featurizer
from ed_jax.text.text_features import TextEncoderSettings, TextFeatureCache
from ed_jax.text.token_embedding import PooledTokenEmbedding, token_mask
from ed_jax.text.tokenizer import load_tokenizer
from ed_jax.train import train_state
from experiments.configs import get_config
from tests.helpers import host_copy, random_batch, same_leaves

#: Depth sentences of the kind the data pipeline writes: the numbers are the signal.
TEXTS = [
    "a road ahead. a car is 7 metres away on the left.",
    "a road ahead. a car is 31 metres away on the right.",
    "a road ahead. a building is 18 metres away in the middle.",
    "a road ahead.",
]


def test_pooled_embedding_is_the_mean_of_the_rows_up_to_end_of_text():
    module = PooledTokenEmbedding(10, 3, rngs=nnx.Rngs(0))
    table = np.asarray(module.token_embedding.embedding[...])
    # start 8, ids 2 and 5, end-of-text 9 (the largest id), then padding 0.
    tokens = np.array([[8, 2, 5, 9, 0, 0], [8, 9, 0, 0, 0, 0]], np.int32)
    np.testing.assert_array_equal(
        np.asarray(token_mask(tokens)), [[1, 1, 1, 1, 0, 0], [1, 1, 0, 0, 0, 0]]
    )
    expected = np.stack([table[[8, 2, 5, 9]].mean(0), table[[8, 9]].mean(0)])
    np.testing.assert_allclose(np.asarray(module(tokens)), expected, rtol=1e-6)
    with pytest.raises(InputError, match="integer token ids"):
        module(tokens.astype(np.float32))


def test_config_names_a_bad_mode_and_a_checkpoint_it_would_ignore():
    with pytest.raises(InputError, match="text_encoder must be one of .*'lstm'"):
        model_config("tiny", text_encoder="lstm")
    with pytest.raises(InputError, match="text.weights '/x/rn50.pt' cannot be used"):
        get_config("tiny", {"model.text_encoder": "embedding", "text.weights": "/x/rn50.pt"})


def test_default_vocabulary_size_is_the_bundled_tokenizers():
    assert model_config("tiny").text_vocab_size == load_tokenizer(None).vocab_size


def test_token_ids_are_cached_beside_the_features_and_checked_against_the_vocabulary(tmp_path):
    settings = TextEncoderSettings(preset="tiny")
    featurizer = TextFeaturizer(settings, text_encoder="embedding", vocab_size=778)
    assert featurizer.encoder is None  # no frozen encoder is built
    keys = [f"train/{i}" for i in range(len(TEXTS))]
    tokens = featurizer.features(keys, TEXTS, tmp_path / "text_x.npz")
    expected = featurizer.tokenizer.encode_batch(TEXTS)
    assert tokens.dtype == np.int32
    np.testing.assert_array_equal(tokens, expected)
    np.testing.assert_array_equal(featurizer.encode(TEXTS), expected)
    cached = TextFeatureCache.load(tmp_path / "text_x_tokens.npz")
    assert cached.features.dtype == np.int32
    np.testing.assert_array_equal(cached.features, expected)
    assert not (tmp_path / "text_x.npz").exists()  # the frozen features' file is not touched
    with pytest.raises(InputError, match=r"model.text_vocab_size 100 is smaller .* \(778 tokens\)"):
        TextFeaturizer(settings, text_encoder="embedding", vocab_size=100)


def test_a_flip_swaps_the_token_ids_with_the_mirrored_texts():
    tokenizer = load_tokenizer(None)
    left, right = tokenizer.encode_batch([TEXTS[0], TEXTS[0].replace("left", "right")])
    example = {"image": np.zeros((4, 6, 3), np.uint8), "text_feature": left}
    example["text_feature_flipped"] = right
    flipped = augment.horizontal_flip(example)
    np.testing.assert_array_equal(flipped["text_feature"], right)
    np.testing.assert_array_equal(flipped["text_feature_flipped"], left)


def _token_batch(config, seed=0):
    h, w = config.model.image_size
    batch = random_batch(seed, config.batch_size, height=h, width=w)
    # One depth per example, as its sentence says: only the text can tell them apart.
    metres = np.array([7.0, 31.0, 18.0, 12.0], np.float32)[: config.batch_size]
    batch["depth"] = np.broadcast_to(metres[:, None, None], (config.batch_size, h, w)).copy()
    featurizer = make_featurizer(config)
    batch["text_feature"] = featurizer.encode(TEXTS[: config.batch_size])
    return batch


@pytest.mark.parametrize(
    ("mode", "module"), [("embedding", "text_embedding"), ("finetune", "text_encoder")]
)
def test_trained_text_encoder_moves_on_text_steps_only_and_its_loss_falls(mode, module):
    config = get_config(
        "tiny",
        {
            "num_devices": 1,
            "model.text_encoder": mode,
            "total_steps": 100,  # the learning rate stays near 1e-2 for the 13 steps here
            "optimizer.learning_rate": 1e-2,
            "optimizer.end_learning_rate": 1e-2,
        },
    )
    assert config.model.text_encoder_trained
    run = Run(config)
    state = run.state
    encoder_leaves = lambda s: s.params["text"][module]  # noqa: E731
    assert module in state.params["text"] and "text_vae" in state.params["text"]
    batch = _token_batch(config)

    before = host_copy(state)
    state, _ = run.steps("image", state, batch)
    after_image = host_copy(state)
    assert same_leaves(encoder_leaves(after_image), encoder_leaves(before))
    assert same_leaves(after_image.params["text"], before.params["text"])
    assert same_leaves(after_image.opt_states["text"], before.opt_states["text"])

    losses = []
    for _ in range(12):
        state, metrics = run.steps("text", state, batch)
        losses.append(float(metrics["loss"]))
    after_text = host_copy(state)
    assert not same_leaves(encoder_leaves(after_text), encoder_leaves(after_image))
    assert int(after_text.opt_states["text"][0].count) == 12
    assert losses[-1] < 0.92 * losses[0], losses
    # Every parameter of the trained encoder is in the text group.
    assert train_state.parameter_counts(after_text)["text"] > 0


def test_a_trained_encoder_refuses_float_features():
    config = get_config("tiny", {"num_devices": 1, "model.text_encoder": "embedding"})
    run = Run(config)
    model = train_state.merge_model(run.graphdef, run.state.params, run.state.rest)
    with pytest.raises(InputError, match="int token ids .* text_encoder='embedding'"):
        model.encode_text(np.zeros((2, 1024), np.float32))
