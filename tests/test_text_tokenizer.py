"""CLIP tokenizer: OpenAI's reference vectors, Hugging Face files, the bundled vocabulary."""

import gzip
import json

import numpy as np
import pytest

from ed_jax.text import clean_text, load_tokenizer
from ed_jax.text.tokenizer import (
    BUNDLED_VOCABULARY,
    CLIP_VOCABULARY_SHA256,
    clip_vocabulary,
    is_clip_vocabulary,
    read_merges_file,
    vocabulary_sha256,
)
from ed_jax.text.vocabulary import build_bundled_vocabulary, description_corpus, train_vocabulary


@pytest.fixture
def clip_files(shared_models):
    return shared_models / "clip_tokenizer"


@pytest.fixture
def reference(clip_files):
    return json.loads((clip_files / "clip_tokenizer_vectors.json").read_text())


@pytest.fixture
def clip_tokenizer(clip_files):
    return load_tokenizer(clip_files / "bpe_simple_vocab_16e6.txt.gz")


def test_reproduces_every_reference_vector(clip_tokenizer, reference):
    assert (clip_tokenizer.sot_id, clip_tokenizer.eot_id) == (reference["sot"], reference["eot"])
    assert clip_tokenizer.vocab_size == 49408
    texts = [vector["text"] for vector in reference["vectors"]]
    contexts = clip_tokenizer.encode_batch(texts)
    assert contexts.dtype == np.int32 and contexts.shape == (len(texts), 77)
    for vector, context in zip(reference["vectors"], contexts, strict=True):
        assert clip_tokenizer.encode(vector["text"]) == vector["bpe_ids"], vector["text"]
        assert context.tolist() == vector["context_77"], vector["text"]
        assert clip_tokenizer.decode(vector["bpe_ids"]) == vector["decoded"], vector["text"]


def test_decode_keeps_token_zero_and_drops_context_padding(clip_tokenizer):
    assert clip_tokenizer.encode("!~") == [0, 349]  # "!" (not word-final) is token 0
    assert clip_tokenizer.decode([0, 349]) == "!~ "
    context = clip_tokenizer.encode_batch(["wow!"])[0]
    assert clip_tokenizer.decode(context) == clip_tokenizer.decode(clip_tokenizer.encode("wow!"))


def test_overlong_text_keeps_76_tokens_then_end_of_text(clip_tokenizer, reference):
    long = max(reference["vectors"], key=lambda v: len(v["bpe_ids"]))
    assert len(long["bpe_ids"]) > 75
    context = clip_tokenizer.encode_batch([long["text"]])[0]
    assert context[:76].tolist() == [49406, *long["bpe_ids"][:75]]
    assert context[76] == 49407
    with pytest.raises(ValueError, match="texts\\[0\\] needs 92 tokens"):
        clip_tokenizer.encode_batch([long["text"]], truncate=False)


def test_hugging_face_files_give_the_same_ids(clip_files, clip_tokenizer, reference, tmp_path):
    merges = read_merges_file(clip_files / "bpe_simple_vocab_16e6.txt.gz", max_merges=48894)
    folder = tmp_path / "hf_vocab"
    folder.mkdir()
    (folder / "vocab.json").write_text(json.dumps(clip_vocabulary(merges)))
    (folder / "merges.txt").write_text("#version: 0.2\n" + "".join(f"{a} {b}\n" for a, b in merges))
    json_folder = tmp_path / "hf_json"
    json_folder.mkdir()
    clip_tokenizer.backend.save(str(json_folder / "tokenizer.json"))
    texts = [vector["text"] for vector in reference["vectors"]]
    expected = np.array([vector["context_77"] for vector in reference["vectors"]])
    for path in (folder, json_folder, json_folder / "tokenizer.json", clip_files):
        tokenizer = load_tokenizer(path)
        np.testing.assert_array_equal(tokenizer.encode_batch(texts), expected)
        # One vocabulary, one fingerprint, whatever the file format.
        assert vocabulary_sha256(tokenizer) == CLIP_VOCABULARY_SHA256, path
        assert is_clip_vocabulary(tokenizer)
    assert not is_clip_vocabulary(load_tokenizer())


def test_text_tokenizer_setting_accepts_the_clip_merges_file(clip_files, reference):
    """`--set text.tokenizer=.../bpe_simple_vocab_16e6.txt.gz` gives CLIP's exact token ids."""
    from flax import nnx

    from ed_jax.text import build_text_encoder
    from experiments.configs import get_config

    path = str(clip_files / "bpe_simple_vocab_16e6.txt.gz")
    config = get_config("tiny", {"text.tokenizer": path, "text.weights": "random"})
    assert config.text.tokenizer == path
    _, tokenizer = build_text_encoder(config.text, rngs=nnx.Rngs(0))
    assert tokenizer.source == path and tokenizer.vocab_size == 49408
    contexts = tokenizer.encode_batch([vector["text"] for vector in reference["vectors"]])
    assert contexts.tolist() == [vector["context_77"] for vector in reference["vectors"]]


def test_clean_text_matches_openai_cleanup():
    assert clean_text("  Mixed \t\n CASE  ") == "mixed case"
    assert clean_text("Tom &amp;amp; Jerry") == "tom & jerry"  # unescaped twice
    assert clean_text("\u201cquoted\u201d") == '"quoted"'


def test_bad_paths_and_inputs_raise_value_error(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_tokenizer(tmp_path / "missing.txt.gz")
    (tmp_path / "vocab.bin").write_bytes(b"")
    with pytest.raises(ValueError, match="unknown tokenizer file type"):
        load_tokenizer(tmp_path / "vocab.bin")
    with pytest.raises(ValueError, match="holds none of"):
        load_tokenizer(tmp_path)
    broken = tmp_path / "broken.txt"
    broken.write_text("#version: 0.2\na b c\n")
    with pytest.raises(ValueError, match="line 2"):
        load_tokenizer(broken)
    with pytest.raises(ValueError, match="sequence of strings"):
        load_tokenizer().encode_batch("a single string")


def test_bundled_vocabulary_is_small_clip_shaped_and_round_trips():
    assert BUNDLED_VOCABULARY.stat().st_size < 1_000_000
    tokenizer = load_tokenizer()
    assert tokenizer.vocab_size < 49408
    assert (tokenizer.sot_id, tokenizer.eot_id) == (
        tokenizer.vocab_size - 2,
        tokenizer.vocab_size - 1,
    )
    sentence = "This object seems to be 12.4 m away and ranks as the 2nd farthest in distance."
    ids = tokenizer.encode(sentence)
    # Trained on these templates: each word is one token; digits are split as in CLIP.
    pieces = "this object seems to be 1 2 . 4 m away and ranks as the 2 nd farthest in distance ."
    assert len(ids) == len(pieces.split())
    assert tokenizer.decode(ids) == pieces + " "
    caption = "A road with three cars on the left, a truck ahead and trees on the right."
    assert (
        tokenizer.decode(tokenizer.encode(caption)).split()
        == clean_text(caption).replace(",", " ,").replace(".", " .").split()
    )
    # Byte-level: any text is encodable, nothing maps to an unknown token.
    odd = "Zebra crossing \u00e9\u00e8 \U0001f697"
    assert tokenizer.decode(tokenizer.encode(odd)).replace(" ", "") == clean_text(odd).replace(
        " ", ""
    )


def test_bundled_vocabulary_regenerates_byte_identical(tmp_path):
    out = tmp_path / "vocab.txt.gz"
    size = build_bundled_vocabulary(out)
    assert out.read_bytes() == BUNDLED_VOCABULARY.read_bytes()
    assert size == load_tokenizer().vocab_size
    with gzip.open(out, "rt") as handle:
        assert "ed_jax description vocabulary" in handle.readline()


def test_trained_merges_make_frequent_words_single_tokens():
    corpus = description_corpus(num_scenes=50, seed=3)
    assert corpus == description_corpus(num_scenes=50, seed=3)
    assert any("seems to be" in text for text in corpus)
    merges = train_vocabulary(corpus, vocab_size=1000)
    assert 0 < len(merges) <= 1000 - 514
    vocabulary = clip_vocabulary(merges)
    assert "farthest</w>" in vocabulary and "distance</w>" in vocabulary
    with pytest.raises(ValueError, match="vocab_size must be >= 514"):
        train_vocabulary(corpus, vocab_size=100)


def test_ascii_fast_path_agrees_with_ftfy():
    ftfy = pytest.importorskip("ftfy")
    import html

    from ed_jax.text.tokenizer import _WHITESPACE

    rng = np.random.default_rng(0)
    alphabet = [chr(c) for c in range(0x20, 0x7F) if c != ord("&")] + ["\t", "\n", "\r\n"]
    for _ in range(2000):
        text = "".join(rng.choice(alphabet, size=int(rng.integers(0, 40))))
        reference = html.unescape(html.unescape(ftfy.fix_text(text))).strip()
        assert clean_text(text) == _WHITESPACE.sub(" ", reference).strip().lower()
