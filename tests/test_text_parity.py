"""Parity of `TextEncoder` with Hugging Face's PyTorch `CLIPTextModelWithProjection`.

Needs torch and transformers (requirements-parity.lock, which ``make test`` installs); skipped
where they are absent, failed when ``CI`` is set. Alone:
``pytest -m parity tests/test_text_parity.py``.
"""

import numpy as np
import pytest

from ed_jax.text import load_text_encoder
from tests.helpers import require_module

pytestmark = pytest.mark.parity

VOCAB, CONTEXT = 99, 16


@pytest.fixture
def torch_and_transformers():
    # Imported here, not at module level: `-m "not parity"` runs must not pay for torch.
    return require_module("torch"), require_module("transformers")


def _random_hf_model(torch, transformers, tmp_path, eos_token_id, hidden_act):
    torch.manual_seed(0)
    config = transformers.CLIPTextConfig(
        vocab_size=VOCAB,
        hidden_size=32,
        intermediate_size=64,  # not 4x: checks that the MLP ratio is read off the weights
        projection_dim=24,
        num_hidden_layers=3,
        num_attention_heads=4,
        max_position_embeddings=CONTEXT,
        hidden_act=hidden_act,
        layer_norm_eps=1e-5,
        eos_token_id=eos_token_id,
        bos_token_id=VOCAB - 2,
        pad_token_id=0,
    )
    model = transformers.CLIPTextModelWithProjection(config).eval()
    # Default init leaves LayerNorms at identity and biases at 0: perturb everything so
    # that every imported tensor matters.
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))
    model.save_pretrained(tmp_path)
    return model


def _tokens(rng, batch, eot):
    tokens = np.zeros((batch, CONTEXT), np.int64)
    for row in range(batch):
        length = int(rng.integers(1, CONTEXT - 1))
        tokens[row, 0] = VOCAB - 2
        tokens[row, 1 : length + 1] = rng.integers(1, VOCAB - 2, length)
        tokens[row, length + 1] = eot
    return tokens


@pytest.mark.parametrize(
    ("eos_token_id", "hidden_act"),
    [(VOCAB - 1, "quick_gelu"), (2, "quick_gelu"), (VOCAB - 1, "gelu")],
)
def test_text_encoder_matches_transformers(
    torch_and_transformers, tmp_path, eos_token_id, hidden_act
):
    torch, transformers = torch_and_transformers
    model = _random_hf_model(torch, transformers, tmp_path, eos_token_id, hidden_act)
    tokens = _tokens(np.random.default_rng(1), batch=5, eot=VOCAB - 1)
    with torch.no_grad():
        expected = model(input_ids=torch.from_numpy(tokens)).text_embeds.numpy()

    encoder = load_text_encoder(tmp_path)
    assert encoder.config.heads == 4 and encoder.config.mlp_ratio == 2
    got = np.asarray(encoder(tokens.astype(np.int32), normalize=False))
    np.testing.assert_allclose(got, expected, atol=1e-5, rtol=0)
    assert np.abs(got - expected).max() <= 1e-5

    normalized = np.asarray(encoder(tokens.astype(np.int32)))
    reference = expected / np.linalg.norm(expected, axis=-1, keepdims=True)
    assert np.abs(normalized - reference).max() <= 1e-5


def test_converted_torch_checkpoint_loads(torch_and_transformers, tmp_path):
    torch, _ = torch_and_transformers
    from ed_jax.text.convert_checkpoint import convert
    from tests.helpers import numpy_clip_text, openai_state_dict, random_tokens

    state = openai_state_dict()
    # A DataParallel-style pickled state dict, as open_clip training writes them.
    torch.save(
        {"state_dict": {f"module.{k}": torch.from_numpy(v) for k, v in state.items()}},
        tmp_path / "clip.pt",
    )
    assert convert(tmp_path / "clip.pt", tmp_path / "clip.safetensors") == len(state) - 1
    encoder = load_text_encoder(tmp_path / "clip.safetensors")
    tokens = random_tokens()
    got = np.asarray(encoder(tokens, normalize=False))
    np.testing.assert_allclose(got, numpy_clip_text(state, tokens), atol=2e-5, rtol=1e-5)
