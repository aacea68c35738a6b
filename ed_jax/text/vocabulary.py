"""The project's own small BPE vocabulary, trained on its description corpus.

OpenAI's vocabulary is not redistributed with the package. When the user gives
no vocabulary, ed_jax tokenises with a vocabulary trained by the `tokenizers`
library's BPE trainer on text generated from this project's own templates: the
scene captioner's phrases and the paper's depth sentences. It keeps CLIP's
layout (byte tokens, their end-of-word forms, merges, start/end of text) and
file format, so it loads through exactly the same code as OpenAI's file.

Regenerate the shipped file (deterministic) with:

    python -m ed_jax.text.vocabulary --out ed_jax/text/assets/ed_jax_bpe.txt.gz
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections.abc import Sequence

import numpy as np
from tokenizers import Tokenizer, models, pre_tokenizers, trainers

from ed_jax.errors import InputError
from ed_jax.text.captions import (
    GROUND_SUBJECTS,
    STUFF_PHRASES,
    count_phrase,
    join_phrases,
)
from ed_jax.text.cityscapes_classes import CLASS_NAMES, OBJECT_CLASSES, caption_word
from ed_jax.text.depth_descriptions import DEPTH_TEMPLATE, ordinal
from ed_jax.text.tokenizer import (
    BUNDLED_VOCABULARY,
    END_OF_WORD,
    clean_text,
    clip_backend,
    clip_vocabulary,
    write_merges_file,
)

DEFAULT_VOCAB_SIZE = 2048
DEFAULT_NUM_SCENES = 4000
_HEADER = "version: 0.2 ed_jax description vocabulary (trained on ed_jax templates)"
_POSITIONS = ("on the left", "ahead", "on the right", "on both sides")
# A few generic street-scene captions in the style of image captioners (ExpansionNet-v2
# on KITTI), so that user caption files also tokenise into whole words.
_GENERIC_CAPTIONS = (
    "a {thing} driving down a street next to {stuff}.",
    "a {thing} parked on the side of the road.",
    "a city street filled with lots of traffic.",
    "a street with {stuff} and a {thing} on it.",
    "a view of a highway with {stuff} in the background.",
    "a car that is driving down the road in the middle of a town.",
    "a black and white photo of a {thing} on a street.",
    "an empty road with {stuff} on the side of it.",
    "a man riding a bike down a street next to a {thing}.",
    "a group of people walking across a street.",
)


def description_corpus(num_scenes: int = DEFAULT_NUM_SCENES, seed: int = 0) -> list[str]:
    """Texts for vocabulary training, generated from the project's templates.

    Each scene gives a captioner-style caption (ground, counted objects with
    positions, background classes), its depth sentences (random depths 0.5-80 m,
    ranks in order, both with and without class names) and a generic caption.

    Args:
        num_scenes: number of scenes to generate.
        seed: NumPy seed; the same seed gives the same corpus.

    Returns:
        A list of texts (several per scene).
    """
    if num_scenes < 1:
        raise InputError(f"num_scenes must be >= 1, got {num_scenes!r}")
    rng = np.random.default_rng(seed)
    subjects = list(GROUND_SUBJECTS.values()) + ["A scene"]
    stuff = list(STUFF_PHRASES.values())
    texts = []
    for _ in range(num_scenes):
        phrases = []
        for class_id in rng.choice(OBJECT_CLASSES, size=rng.integers(0, 4), replace=False):
            count = int(rng.choice([1, 1, 2, 3, 4, 5, 6, 8, 12, 15]))
            words = caption_word(class_id, 1), caption_word(class_id, 2)
            phrases.append(f"{count_phrase(count, *words)} {rng.choice(_POSITIONS[:3])}")
        for phrase in rng.choice(stuff, size=rng.integers(0, 3), replace=False):
            phrases.append(f"{phrase} {rng.choice(_POSITIONS)}")
        subject = str(rng.choice(subjects))
        texts.append(f"{subject} with {join_phrases(phrases)}." if phrases else f"{subject}.")

        depths = np.sort(rng.uniform(0.5, 80.0, size=rng.integers(1, 12)))
        for rank, depth in enumerate(depths, start=1):
            name = CLASS_NAMES[int(rng.choice(OBJECT_CLASSES))]
            named = rng.random() < 0.5
            texts.append(
                DEPTH_TEMPLATE.format(
                    subject=f"The {name}" if named else "This object",
                    depth=f"{depth:.{int(rng.integers(0, 3))}f}",
                    rank=ordinal(rank),
                )
            )
        template = str(rng.choice(_GENERIC_CAPTIONS))
        thing = caption_word(int(rng.choice(OBJECT_CLASSES)))
        texts.append(template.format(thing=thing, stuff=str(rng.choice(stuff)).split(" ")[-1]))
    return texts


def _merge_pairs(trained: Tokenizer) -> list[tuple[str, str]]:
    merges = json.loads(trained.to_str())["model"]["merges"]
    # `tokenizers` writes merges as [left, right] pairs (older versions: "left right").
    return [tuple(m) if isinstance(m, list) else tuple(m.split(" ")) for m in merges]


def train_vocabulary(
    texts: Sequence[str], vocab_size: int = DEFAULT_VOCAB_SIZE, *, min_frequency: int = 2
) -> list[tuple[str, str]]:
    """Trains CLIP-style BPE merges on texts with the `tokenizers` BPE trainer.

    The texts go through CLIP's clean-up and pre-tokenisation, so the merges fit
    `ClipTokenizer` exactly.

    Args:
        texts: training texts.
        vocab_size: target vocabulary size in CLIP's layout (512 byte tokens +
            merges + 2 special tokens); fewer when the corpus runs out of pairs.
        min_frequency: a pair must occur this often to be merged.

    Returns:
        The merges, in priority order.
    """
    if vocab_size < 514:
        raise InputError(f"vocab_size must be >= 514 (512 byte tokens + 2), got {vocab_size!r}")
    backend = Tokenizer(models.BPE(end_of_word_suffix=END_OF_WORD))
    backend.pre_tokenizer = clip_backend({}, []).pre_tokenizer
    trainer = trainers.BpeTrainer(
        # The trainer counts its own alphabet (< 512 entries) in vocab_size, so asking
        # for vocab_size always yields enough merges; the surplus is cut below.
        vocab_size=vocab_size,
        min_frequency=min_frequency,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        end_of_word_suffix=END_OF_WORD,
        show_progress=False,
    )
    backend.train_from_iterator([clean_text(t) for t in texts], trainer=trainer)
    merges = _merge_pairs(backend)[: vocab_size - 514]
    clip_vocabulary(merges)  # raises if the merges do not form a valid CLIP vocabulary
    return merges


def build_bundled_vocabulary(
    out: str | pathlib.Path = BUNDLED_VOCABULARY,
    *,
    vocab_size: int = DEFAULT_VOCAB_SIZE,
    num_scenes: int = DEFAULT_NUM_SCENES,
    seed: int = 0,
) -> int:
    """Generates the corpus, trains the merges and writes them; returns the vocabulary size."""
    merges = train_vocabulary(description_corpus(num_scenes, seed), vocab_size)
    pathlib.Path(out).parent.mkdir(parents=True, exist_ok=True)
    header = f"{_HEADER}; num_scenes={num_scenes} seed={seed} vocab_size={vocab_size}"
    write_merges_file(out, merges, header=header)
    return len(clip_vocabulary(merges))


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(BUNDLED_VOCABULARY))
    parser.add_argument("--vocab-size", type=int, default=DEFAULT_VOCAB_SIZE)
    parser.add_argument("--num-scenes", type=int, default=DEFAULT_NUM_SCENES)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    size = build_bundled_vocabulary(
        args.out, vocab_size=args.vocab_size, num_scenes=args.num_scenes, seed=args.seed
    )
    print(json.dumps({"out": args.out, "vocab_size": size}))


if __name__ == "__main__":
    main()
