"""CLIP text encoder: architecture against a NumPy reference, weight import, errors."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from safetensors.numpy import save_file

from ed_jax.text import (
    TextEncoder,
    load_text_encoder,
    load_text_encoder_weights,
    save_openai_npz,
    text_encoder_config,
)
from ed_jax.text.text_encoder import quick_gelu
from tests.helpers import (
    CONTEXT,
    LAYERS,
    OUT,
    VOCAB,
    WIDTH,
    numpy_clip_text,
    openai_state_dict,
    random_tokens,
)


def hf_state_dict(sd):
    """The same weights in Hugging Face `CLIPTextModelWithProjection` names."""
    hf = {
        "text_model.embeddings.token_embedding.weight": sd["token_embedding.weight"],
        "text_model.embeddings.position_embedding.weight": sd["positional_embedding"],
        "text_model.final_layer_norm.weight": sd["ln_final.weight"],
        "text_model.final_layer_norm.bias": sd["ln_final.bias"],
        "text_projection.weight": np.ascontiguousarray(sd["text_projection"].T),
        "vision_model.embeddings.patch_embedding.weight": sd["visual.conv1.weight"],
    }
    for i in range(LAYERS):
        o, h = f"transformer.resblocks.{i}.", f"text_model.encoder.layers.{i}."
        for name, w, b in zip(
            ("q_proj", "k_proj", "v_proj"),
            np.split(sd[o + "attn.in_proj_weight"], 3),
            np.split(sd[o + "attn.in_proj_bias"], 3),
            strict=True,
        ):
            hf[f"{h}self_attn.{name}.weight"] = np.ascontiguousarray(w)
            hf[f"{h}self_attn.{name}.bias"] = np.ascontiguousarray(b)
        pairs = [
            ("self_attn.out_proj", "attn.out_proj"),
            ("layer_norm1", "ln_1"),
            ("layer_norm2", "ln_2"),
            ("mlp.fc1", "mlp.c_fc"),
            ("mlp.fc2", "mlp.c_proj"),
        ]
        for hf_name, openai_name in pairs:
            for suffix in ("weight", "bias"):
                hf[f"{h}{hf_name}.{suffix}"] = sd[f"{o}{openai_name}.{suffix}"]
    return hf


def test_openai_import_matches_numpy_reference(tmp_path):
    sd = openai_state_dict()
    np.savez(tmp_path / "clip.npz", **sd)
    encoder = load_text_encoder(tmp_path / "clip.npz")
    config = encoder.config
    assert (config.vocab_size, config.width, config.layers, config.heads) == (VOCAB, WIDTH, 2, 2)
    assert (config.context_length, config.output_dim, config.mlp_ratio) == (CONTEXT, OUT, 4)
    tokens = random_tokens()
    expected = numpy_clip_text(sd, tokens)
    raw = np.asarray(encoder(jnp.asarray(tokens), normalize=False))
    np.testing.assert_allclose(raw, expected, atol=2e-5, rtol=1e-5)
    normalized = np.asarray(encoder(jnp.asarray(tokens)))
    np.testing.assert_allclose(np.linalg.norm(normalized, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(
        normalized, expected / np.linalg.norm(expected, axis=-1, keepdims=True), atol=2e-6
    )


def test_openai_safetensors_with_module_prefix(tmp_path):
    sd = openai_state_dict()
    save_file({f"module.{k}": v for k, v in sd.items()}, str(tmp_path / "clip.safetensors"))
    encoder = load_text_encoder(tmp_path / "clip.safetensors")
    tokens = random_tokens()
    got = np.asarray(encoder(jnp.asarray(tokens), normalize=False))
    np.testing.assert_allclose(got, numpy_clip_text(sd, tokens), atol=2e-5, rtol=1e-5)


def test_huggingface_safetensors_import_gives_the_same_encoder(tmp_path):
    sd = openai_state_dict()
    save_file(hf_state_dict(sd), str(tmp_path / "model.safetensors"))
    (tmp_path / "config.json").write_text(
        json.dumps({"num_attention_heads": 2, "hidden_act": "quick_gelu", "eos_token_id": 2})
    )
    tokens = random_tokens()
    expected = numpy_clip_text(sd, tokens)
    for path in (tmp_path, tmp_path / "model.safetensors"):
        encoder = load_text_encoder(path)
        assert encoder.config.eot_token_id is None  # legacy eos id 2: argmax pooling
        got = np.asarray(encoder(jnp.asarray(tokens), normalize=False))
        np.testing.assert_allclose(got, expected, atol=2e-5, rtol=1e-5)


@pytest.fixture(scope="module")
def small_encoder(tmp_path_factory):
    path = tmp_path_factory.mktemp("clip") / "small.npz"
    np.savez(path, **openai_state_dict())
    return load_text_encoder(path)


def test_round_trip_through_openai_npz(small_encoder, tmp_path):
    save_openai_npz(small_encoder, tmp_path / "saved.npz")
    tokens = random_tokens()
    expected = np.asarray(small_encoder(tokens))
    loaded = load_text_encoder(tmp_path / "saved.npz")
    np.testing.assert_array_equal(np.asarray(loaded(tokens)), expected)
    np.savez(tmp_path / "other.npz", **openai_state_dict(seed=5))
    other = load_text_encoder(tmp_path / "other.npz")
    assert not np.allclose(np.asarray(other(tokens)), expected)
    load_text_encoder_weights(other, tmp_path / "saved.npz")
    np.testing.assert_array_equal(np.asarray(other(tokens)), expected)


def test_random_initialisation_follows_clip():
    encoder = TextEncoder("tiny", rngs=nnx.Rngs(0), vocab_size=500)
    assert encoder.config.width == 64 and encoder.config.output_dim == 1024
    assert float(jnp.std(encoder.token_embedding.embedding[...])) == pytest.approx(0.02, rel=0.05)
    assert float(jnp.std(encoder.positional_embedding[...])) == pytest.approx(0.01, rel=0.05)
    assert float(jnp.std(encoder.text_projection[...])) == pytest.approx(64**-0.5, rel=0.05)
    tokens = np.zeros((2, 77), np.int32)
    tokens[:, :4] = [[498, 320, 17, 499], [498, 161, 499, 0]]
    features = np.asarray(encoder(tokens))
    assert features.shape == (2, 1024)
    np.testing.assert_allclose(np.linalg.norm(features, axis=-1), 1.0, atol=1e-6)


def test_causal_mask_and_end_of_text_pooling(small_encoder, tmp_path):
    encoder = small_encoder
    tokens = random_tokens(batch=2)
    base = np.asarray(encoder(tokens))
    eot = tokens.argmax(-1)
    after = tokens.copy()
    after[0, eot[0] + 1 :] = 7  # tokens after end of text: invisible to the causal pool
    np.testing.assert_allclose(np.asarray(encoder(after)), base, atol=1e-6)
    before = tokens.copy()
    before[0, 1] = (before[0, 1] % (VOCAB - 3)) + 1
    changed = np.asarray(encoder(before))
    assert not np.allclose(changed[0], base[0], atol=1e-4)
    np.testing.assert_allclose(changed[1], base[1], atol=1e-6)  # rows are independent
    # With an explicit end-of-text id, pooling is at its first occurrence.
    np.savez(tmp_path / "small.npz", **openai_state_dict())
    by_id = load_text_encoder(tmp_path / "small.npz", eot_token_id=5)
    with_five = tokens.copy()
    with_five[:, 3] = 5
    pooled = np.asarray(by_id.pooled_positions(jnp.asarray(with_five)))
    np.testing.assert_array_equal(pooled, [3, 3])
    np.testing.assert_array_equal(np.asarray(by_id.pooled_positions(jnp.asarray(tokens))), eot)


def test_rn50_preset_shapes_without_allocating():
    encoder = nnx.eval_shape(lambda: TextEncoder("rn50", rngs=nnx.Rngs(0)))
    count = sum(x.size for x in jax.tree.leaves(nnx.state(encoder, nnx.Param)))
    width, layers, vocab = 512, 12, 49408
    block = 4 * (width * width + width) + 2 * width * 4 * width + 4 * width + width + 4 * width
    assert count == vocab * width + 77 * width + layers * block + 2 * width + width * 1024
    features = nnx.eval_shape(lambda m: m(jnp.zeros((8, 77), jnp.int32)), encoder)
    assert features.shape == (8, 1024) and features.dtype == jnp.float32
    assert text_encoder_config("vit_b32").output_dim == 512


def test_quick_gelu_values():
    x = jnp.array([-2.0, 0.0, 1.0, 3.0])
    np.testing.assert_allclose(quick_gelu(x), x / (1 + jnp.exp(-1.702 * x)), rtol=1e-6)
    assert float(quick_gelu(jnp.array(0.0))) == 0.0


def test_import_errors_name_the_key(tmp_path):
    sd = openai_state_dict()
    missing = {k: v for k, v in sd.items() if k != "transformer.resblocks.1.mlp.c_fc.bias"}
    np.savez(tmp_path / "missing.npz", **missing)
    with pytest.raises(ValueError, match="missing text-encoder keys.*resblocks.1.mlp.c_fc.bias"):
        load_text_encoder(tmp_path / "missing.npz")
    np.savez(tmp_path / "extra.npz", **sd, **{"transformer.resblocks.0.attn.gate": np.ones(3)})
    with pytest.raises(ValueError, match="unexpected text-encoder keys.*attn.gate"):
        load_text_encoder(tmp_path / "extra.npz")
    np.savez(tmp_path / "ok.npz", **sd)
    with pytest.raises(
        ValueError, match="'ln_final.bias' has shape \\(128,\\), the encoder expects \\(64,\\)"
    ):
        load_text_encoder(tmp_path / "ok.npz", preset="tiny")
    (tmp_path / "model.bin").write_bytes(b"pickle")
    with pytest.raises(ValueError, match="PyTorch pickles are not loaded"):
        load_text_encoder(tmp_path / "model.bin")
    np.savez(tmp_path / "other.npz", weight=np.ones(3))
    with pytest.raises(ValueError, match="no CLIP text encoder"):
        load_text_encoder(tmp_path / "other.npz")
    with pytest.raises(ValueError, match="not found"):
        load_text_encoder(tmp_path / "nothing.safetensors")


def test_config_validation(small_encoder):
    with pytest.raises(ValueError, match="preset"):
        TextEncoder("rn101", rngs=nnx.Rngs(0))
    with pytest.raises(ValueError, match="divisible"):
        text_encoder_config("tiny", heads=3)
    with pytest.raises(ValueError, match="width"):
        text_encoder_config("tiny", width=0)
    with pytest.raises(ValueError, match="tokens must be"):
        small_encoder(jnp.zeros((2, CONTEXT + 1), jnp.int32))
    with pytest.raises(ValueError, match="integer"):
        small_encoder(jnp.zeros((2, CONTEXT), jnp.float32))
