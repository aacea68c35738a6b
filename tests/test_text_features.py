"""Encoder settings, batched feature encoding and the per-example feature cache."""

import numpy as np
import pytest
from flax import nnx

from ed_jax.text import (
    TextEncoderSettings,
    TextFeatureCache,
    build_text_encoder,
    cache_text_features,
    encode_texts,
    encoder_fingerprint,
    load_text_encoder,
    save_openai_npz,
)
from ed_jax.text.text_features import CLIP_TOKENIZER_ENV
from ed_jax.text.tokenizer import (
    BUNDLED_VOCABULARY,
    CLIP_VOCABULARY_SHA256,
    load_tokenizer,
    read_merges_file,
    vocabulary_sha256,
    write_merges_file,
)

TEXTS = [
    "A road with a car ahead.",
    "This object seems to be 7.9 m away and ranks as the 1st farthest in distance.",
    "A sidewalk with trees on the left.",
    "",
    "A road with three cars on the left and buildings on both sides.",
]


@pytest.fixture(scope="module")
def encoder_and_tokenizer():
    return build_text_encoder(TextEncoderSettings(preset="tiny"), rngs=nnx.Rngs(0))


def test_encode_texts_matches_direct_call_for_any_batch_size(encoder_and_tokenizer):
    encoder, tokenizer = encoder_and_tokenizer
    direct = np.asarray(encoder(tokenizer.encode_batch(TEXTS)))
    for batch_size in (2, 5):
        features = encode_texts(encoder, tokenizer, TEXTS, batch_size=batch_size)
        assert features.shape == (5, 1024) and features.dtype == np.float32
        np.testing.assert_allclose(features, direct, atol=1e-5)
    assert not np.allclose(direct[0], direct[2], atol=1e-3)
    assert encode_texts(encoder, tokenizer, []).shape == (0, 1024)
    with pytest.raises(ValueError, match="sequence of strings"):
        encode_texts(encoder, tokenizer, "one text")


def test_cache_is_built_once_and_reused(encoder_and_tokenizer, tmp_path):
    encoder, tokenizer = encoder_and_tokenizer
    keys = [f"frame_{i:03d}" for i in range(len(TEXTS))]
    path = tmp_path / "cache" / "text_features.npz"
    cache = cache_text_features(path, keys, TEXTS, encoder, tokenizer, batch_size=2)
    assert path.is_file()
    np.testing.assert_allclose(
        cache.lookup(["frame_004", "frame_001"]),
        encode_texts(encoder, tokenizer, [TEXTS[4], TEXTS[1]]),
        atol=1e-5,
    )
    written = path.stat().st_mtime_ns
    again = cache_text_features(path, keys, TEXTS, encoder, tokenizer)
    assert path.stat().st_mtime_ns == written  # reused, not recomputed
    np.testing.assert_array_equal(again.features, cache.features)
    with pytest.raises(KeyError, match="frame_999"):
        cache.lookup(["frame_999"])
    # Changed texts invalidate the cache.
    changed = cache_text_features(path, keys, TEXTS[::-1], encoder, tokenizer)
    np.testing.assert_allclose(
        changed.lookup(["frame_000"]), cache.lookup(["frame_004"]), atol=1e-5
    )
    with pytest.raises(ValueError, match="keys and texts must align"):
        cache_text_features(path, keys[:2], TEXTS, encoder, tokenizer)


def test_cache_from_another_encoder_is_detected(encoder_and_tokenizer, tmp_path):
    encoder, tokenizer = encoder_and_tokenizer
    fingerprint = encoder_fingerprint(encoder, tokenizer)
    assert fingerprint == encoder_fingerprint(encoder, tokenizer)
    path = tmp_path / "features.npz"
    cache_text_features(path, ["a", "b"], TEXTS[:2], encoder, tokenizer)
    assert TextFeatureCache.load(path, fingerprint=fingerprint).texts.tolist() == TEXTS[:2]
    save_openai_npz(encoder, tmp_path / "weights.npz")
    other = load_text_encoder(tmp_path / "weights.npz", preset="tiny")
    assert encoder_fingerprint(other, tokenizer) == fingerprint  # same weights, same fingerprint
    other.ln_final.bias[...] = other.ln_final.bias[...] + 0.1
    with pytest.raises(ValueError, match="another encoder"):
        TextFeatureCache.load(path, fingerprint=encoder_fingerprint(other, tokenizer))
    with pytest.raises(ValueError, match="unique"):
        TextFeatureCache(
            keys=np.array(["a", "a"]),
            texts=np.array(["x", "y"]),
            features=np.zeros((2, 3), np.float32),
            fingerprint="",
        )


def test_settings_flag_and_validation(encoder_and_tokenizer, tmp_path):
    assert TextEncoderSettings().frozen and TextEncoderSettings().cache_features
    assert TextEncoderSettings().preset == "rn50"
    assert not TextEncoderSettings(frozen=False).cache_features
    with pytest.raises(ValueError, match="preset"):
        TextEncoderSettings(preset="bert")
    with pytest.raises(ValueError, match="frozen"):
        TextEncoderSettings(frozen="yes")
    with pytest.raises(ValueError, match="batch_size"):
        TextEncoderSettings(batch_size=0)
    encoder, _ = encoder_and_tokenizer
    save_openai_npz(encoder, tmp_path / "tiny.npz")
    with pytest.raises(ValueError, match="checkpoint has 2 transformer layers.* has 12"):
        build_text_encoder(
            TextEncoderSettings(preset="vit_b32", weights=str(tmp_path / "tiny.npz")),
            rngs=nnx.Rngs(1),
        )
    assert (
        TextEncoderSettings().random_weights
        and TextEncoderSettings(weights="random").random_weights
    )
    assert not TextEncoderSettings(weights="clip.npz").random_weights


@pytest.fixture
def clip_merges(shared_models):
    return shared_models / "clip_tokenizer" / "bpe_simple_vocab_16e6.txt.gz"


@pytest.fixture
def tiny_checkpoint(encoder_and_tokenizer, tmp_path, monkeypatch):
    """A CLIP-layout checkpoint of the tiny encoder (49,408 token rows, as every CLIP's)."""
    monkeypatch.delenv(CLIP_TOKENIZER_ENV, raising=False)
    folder = tmp_path / "weights"
    folder.mkdir()
    save_openai_npz(encoder_and_tokenizer[0], folder / "tiny.npz")
    return folder / "tiny.npz"


def _build(weights, tokenizer=None):
    settings = TextEncoderSettings(preset="tiny", weights=str(weights), tokenizer=tokenizer)
    return build_text_encoder(settings, rngs=nnx.Rngs(1))


def test_weights_without_a_vocabulary_say_what_to_pass(tiny_checkpoint):
    with pytest.raises(
        ValueError, match="text.tokenizer=PATH/bpe_simple_vocab_16e6.txt.gz"
    ) as error:
        _build(tiny_checkpoint)
    assert str(tiny_checkpoint) in str(error.value) and CLIP_TOKENIZER_ENV in str(error.value)


def test_weights_read_with_the_bundled_vocabulary_are_refused_naming_both_files(tiny_checkpoint):
    with pytest.raises(ValueError, match=r"\(778 tokens\) is not the vocabulary") as error:
        _build(tiny_checkpoint, tokenizer=str(BUNDLED_VOCABULARY))
    message = str(error.value)
    assert str(BUNDLED_VOCABULARY) in message and str(tiny_checkpoint) in message
    assert "49408 rows" in message


def test_a_clip_sized_vocabulary_that_is_not_clips_is_refused(
    tiny_checkpoint, clip_merges, tmp_path
):
    # Same size (49,408 ids), two merges in another order: ids of two tokens swap.
    merges = read_merges_file(clip_merges, max_merges=48894)
    merges[100], merges[101] = merges[101], merges[100]
    other = tmp_path / "other_vocab.txt"
    write_merges_file(other, merges, header="version: 0.2 reordered")
    assert load_tokenizer(other).vocab_size == 49408
    with pytest.raises(ValueError, match="is not CLIP's vocabulary") as error:
        _build(tiny_checkpoint, tokenizer=str(other))
    assert str(other) in str(error.value) and str(tiny_checkpoint) in str(error.value)


def test_clip_vocabulary_is_found_explicitly_beside_the_weights_or_by_env(
    tiny_checkpoint, clip_merges, monkeypatch, encoder_and_tokenizer
):
    encoder, _ = encoder_and_tokenizer
    loaded, tokenizer = _build(tiny_checkpoint, tokenizer=str(clip_merges))
    assert loaded.config == encoder.config and tokenizer.vocab_size == 49408
    assert vocabulary_sha256(tokenizer) == CLIP_VOCABULARY_SHA256
    monkeypatch.setenv(CLIP_TOKENIZER_ENV, str(clip_merges))
    assert _build(tiny_checkpoint)[1].source == str(clip_merges)
    monkeypatch.delenv(CLIP_TOKENIZER_ENV)
    # A copy beside the checkpoint (a Hugging Face folder holds its own tokenizer.json).
    beside = tiny_checkpoint.parent / clip_merges.name
    beside.write_bytes(clip_merges.read_bytes())
    assert _build(tiny_checkpoint)[1].source == str(beside)
    np.testing.assert_allclose(
        encode_texts(loaded, tokenizer, TEXTS[:2]),
        np.asarray(encoder(tokenizer.encode_batch(TEXTS[:2]))),
        rtol=1e-5,
        atol=1e-6,
    )


def test_a_save_that_fails_midway_keeps_the_previous_cache(encoder_and_tokenizer, tmp_path):
    encoder, tokenizer = encoder_and_tokenizer
    path = tmp_path / "features.npz"
    old = cache_text_features(path, ["a", "b"], TEXTS[:2], encoder, tokenizer)
    before = path.read_bytes()
    new = TextFeatureCache(
        keys=np.array(["c"]), texts=np.array([TEXTS[2]]), features=np.ones((1, 3), np.float32),
        fingerprint=old.fingerprint,
    )  # fmt: skip

    class Killed(Exception):
        pass

    def savez_then_die(file, **arrays):
        file.write(b"PK\x03\x04 half an archive")
        raise Killed

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(np, "savez", savez_then_die)
        with pytest.raises(Killed):
            new.save(path)
    assert path.read_bytes() == before  # the old cache, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["features.npz"]  # no temporary left
    new.save(path)
    assert TextFeatureCache.load(path).keys.tolist() == ["c"]


def test_an_unreadable_cache_is_rebuilt(encoder_and_tokenizer, tmp_path):
    encoder, tokenizer = encoder_and_tokenizer
    path = tmp_path / "features.npz"
    whole = cache_text_features(path, ["a", "b"], TEXTS[:2], encoder, tokenizer)
    path.write_bytes(path.read_bytes()[:100])  # truncated, as a kill mid-write used to leave it
    rebuilt = cache_text_features(path, ["a", "b"], TEXTS[:2], encoder, tokenizer)
    np.testing.assert_array_equal(rebuilt.features, whole.features)
    assert TextFeatureCache.load(path).keys.tolist() == ["a", "b"]
