"""T_combined and its truncation to CLIP's 77-token context."""

import numpy as np
import pytest

from ed_jax.text import combine_text, load_tokenizer, ordinal, split_sentences

CAPTION = "A road with three cars on the left, a truck ahead and trees on the right."


def sentences(n):
    return [
        f"This object seems to be {2.5 * k:.1f} m away and ranks as the {ordinal(k)} farthest "
        "in distance."
        for k in range(1, n + 1)
    ]


@pytest.fixture(scope="module")
def tokenizer():
    return load_tokenizer()


def test_short_text_is_caption_then_all_sentences(tokenizer):
    text = combine_text(CAPTION, sentences(2), tokenizer=tokenizer)
    assert text == " ".join([CAPTION, *sentences(2)])
    assert combine_text(CAPTION, sentences(2), use_depth=False) == CAPTION
    assert combine_text(CAPTION, sentences(2), use_caption=False) == " ".join(sentences(2))
    assert combine_text(CAPTION, sentences(2), use_caption=False, use_depth=False) == ""
    assert combine_text("", sentences(1)) == sentences(1)[0]


def test_truncation_keeps_caption_and_whole_nearest_sentences(tokenizer):
    many = sentences(20)
    text = combine_text(CAPTION, many, tokenizer=tokenizer)
    assert text.startswith(CAPTION + " ")
    kept = split_sentences(text)[1:]
    # Whole sentences only, and exactly the nearest ones, in order.
    assert kept == many[: len(kept)]
    assert 1 <= len(kept) < len(many)
    assert tokenizer.count_tokens(text) <= 77
    # One more sentence would not have fitted.
    assert tokenizer.count_tokens(text + " " + many[len(kept)]) > 77
    # Nothing is cut by the tokenizer: the context ends with end-of-text before padding.
    context = tokenizer.encode_batch([text])[0]
    assert tokenizer.decode(context).split() == tokenizer.decode(tokenizer.encode(text)).split()


def test_truncation_with_the_clip_vocabulary(shared_models):
    clip = load_tokenizer(shared_models / "clip_tokenizer" / "bpe_simple_vocab_16e6.txt.gz")
    text = combine_text(CAPTION, sentences(10), tokenizer=clip)
    kept = split_sentences(text)
    assert kept[0] == CAPTION and kept[1:] == sentences(10)[: len(kept) - 1]
    assert (
        clip.count_tokens(text) <= 77 < clip.count_tokens(text + " " + sentences(10)[len(kept) - 1])
    )


def test_multi_sentence_caption_keeps_first_sentence_and_whole_others(tokenizer):
    caption = " ".join(f"Sentence number {k} of a long caption about the road." for k in range(12))
    text = combine_text(caption, sentences(3), tokenizer=tokenizer)
    kept = split_sentences(text)
    caption_sentences = split_sentences(caption)
    assert kept == caption_sentences[: len(kept)]
    assert 1 < len(kept) < len(caption_sentences)
    assert tokenizer.count_tokens(text) <= 77
    # A single caption sentence longer than the context is kept whole (the tokenizer cuts it).
    huge = "A road " + "with many cars " * 40 + "."
    assert combine_text(huge, sentences(3), tokenizer=tokenizer) == huge


def test_random_inputs_never_exceed_context_or_split_sentences(tokenizer):
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = int(rng.integers(0, 15))
        candidates = sentences(n)
        budget = int(rng.integers(20, 120))
        text = combine_text(CAPTION, candidates, tokenizer=tokenizer, context_length=budget)
        kept = split_sentences(text)
        assert kept[0] == CAPTION
        assert kept[1:] == candidates[: len(kept) - 1]
        assert tokenizer.count_tokens(text) <= max(budget, tokenizer.count_tokens(CAPTION))


def test_sentences_must_be_a_list():
    with pytest.raises(ValueError, match="sentences must be a list"):
        combine_text(CAPTION, "This object seems to be 1 m away.")
