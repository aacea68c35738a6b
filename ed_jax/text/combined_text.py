"""T_combined: the caption followed by the depth sentences, fitted to CLIP's context.

Truncation policy (CLIP sees 77 tokens: start, 75 text tokens, end):
  1. whole sentences only: a sentence that does not fit is left out, never cut;
  2. the caption comes first and is kept (when even the caption's first sentence is
     longer than the context, it is the only text and the tokenizer's hard cut applies);
  3. then depth sentences in the order given, which `depth_sentences` makes nearest
     first, until the first one that does not fit: the text keeps the k nearest
     objects, so their ranks 1st..k-th stay consistent.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Sequence

from ed_jax.errors import InputError
from ed_jax.text.tokenizer import ClipTokenizer, load_tokenizer

_SENTENCE_END = re.compile(r"(?<=[.!?])\s+")


@functools.cache
def default_tokenizer() -> ClipTokenizer:
    """The bundled description vocabulary, loaded once."""
    return load_tokenizer()


def split_sentences(text: str) -> list[str]:
    """Sentences of a text, split after '.', '!' or '?' followed by whitespace."""
    return [part.strip() for part in _SENTENCE_END.split(text.strip()) if part.strip()]


def fit_sentences(
    sentences: Sequence[str],
    tokenizer: ClipTokenizer,
    *,
    prefix: Sequence[str] = (),
    context_length: int | None = None,
) -> list[str]:
    """The longest leading run of `sentences` that fits after `prefix`.

    Args:
        sentences: candidate sentences, in priority order.
        tokenizer: the tokenizer the text will be encoded with.
        prefix: sentences already kept.
        context_length: token budget including start and end of text
            (default: the tokenizer's).

    Returns:
        sentences[:k] for the largest k with `prefix + sentences[:k]` within the budget.
    """
    budget = tokenizer.context_length if context_length is None else int(context_length)
    kept: list[str] = []
    for sentence in sentences:
        # Counting the joined text (not per sentence) stays right for any tokenizer.
        if tokenizer.count_tokens(" ".join([*prefix, *kept, sentence])) > budget:
            break
        kept.append(sentence)
    return kept


def combine_text(
    caption: str,
    sentences: Sequence[str],
    use_caption: bool = True,
    use_depth: bool = True,
    tokenizer: ClipTokenizer | None = None,
    *,
    context_length: int | None = None,
) -> str:
    """T_combined = caption, then depth sentences, within the context (policy above).

    Args:
        caption: scene caption (may hold several sentences).
        sentences: depth sentences, nearest object first.
        use_caption: include the caption (ablation "TD").
        use_depth: include the depth sentences (ablation "DD").
        tokenizer: the tokenizer used for encoding (default: the bundled vocabulary;
            pass the CLIP tokenizer when encoding with real CLIP weights, token counts differ).
        context_length: token budget (default: the tokenizer's, 77).

    Returns:
        The combined text; "" when both parts are off or empty.
    """
    if isinstance(sentences, str):
        raise InputError(f"sentences must be a list of sentences, got the string {sentences!r}")
    tokenizer = default_tokenizer() if tokenizer is None else tokenizer
    kept: list[str] = []
    if use_caption and caption.strip():
        caption_sentences = split_sentences(caption)
        kept = caption_sentences[:1]
        kept += fit_sentences(
            caption_sentences[1:], tokenizer, prefix=kept, context_length=context_length
        )
    if use_depth:
        kept += fit_sentences(
            [s.strip() for s in sentences if s.strip()],
            tokenizer,
            prefix=kept,
            context_length=context_length,
        )
    return " ".join(kept)
