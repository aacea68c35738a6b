"""Text features of examples: T_combined per example, encoded once by a frozen text encoder.

The paper encodes each image's combined text (caption and/or depth sentences, by the
Table 6 switches TD and DD) once with a frozen CLIP text encoder. `TextFeaturizer` holds
that encoder and its tokenizer; `add_text_features` encodes a split's texts and caches the
features in an ``.npz`` keyed by what determines them.

A model whose text encoder is trained (``ModelConfig.text_encoder`` "finetune" or
"embedding", issue 18 item 5) reads token ids instead: the featurizer then holds the
tokenizer only and caches the ids (``cache_text_tokens``) under the same batch key,
``text_feature``, so batching, flips and inference carry them like features.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
from flax import nnx

from ed_jax.cache import cache_key, default_cache_dir
from ed_jax.errors import InputError
from ed_jax.text.combined_text import combine_text, split_sentences
from ed_jax.text.text_features import (
    build_text_encoder,
    cache_text_features,
    cache_text_tokens,
    encode_texts,
    resolve_tokenizer,
)
from ed_jax.text.tokenizer import load_tokenizer
from ed_jax.train.model_init import init_module


def combined_texts(arrays: dict, *, use_caption: bool, use_depth: bool, tokenizer) -> list[str]:
    """T_combined per example (ablation switches TD = caption, DD = depth sentences)."""
    texts = []
    for caption, depth_text in zip(arrays["caption"], arrays["depth_text"], strict=True):
        texts.append(
            combine_text(
                str(caption),
                split_sentences(str(depth_text)),
                use_caption=use_caption,
                use_depth=use_depth,
                tokenizer=tokenizer,
            )
        )
    return texts


@dataclasses.dataclass
class TextFeaturizer:
    """Turns example texts into the model's text input, cached.

    With ``text_encoder="frozen"`` it holds the frozen encoder + tokenizer and gives features
    [N, F] float32; with a trained encoder ("finetune", "embedding") it holds the tokenizer
    only and gives token ids [N, context_length] int32 (the encoder runs in the train step).

    Attributes:
        settings: ``ed_jax.text.TextEncoderSettings``.
        seed: the frozen encoder's initialisation (random weights).
        text_encoder: ``ModelConfig.text_encoder``.
        vocab_size: ``ModelConfig.text_vocab_size`` (rows of a trained encoder's embedding).
    """

    settings: object  # ed_jax.text.TextEncoderSettings
    seed: int = 0
    text_encoder: str = "frozen"
    vocab_size: int | None = None

    def __post_init__(self):
        if self.trained:
            self.encoder = None
            self.tokenizer = load_tokenizer(resolve_tokenizer(self.settings))
            if self.vocab_size is not None and self.tokenizer.vocab_size > self.vocab_size:
                raise InputError(
                    f"model.text_vocab_size {self.vocab_size} is smaller than the vocabulary "
                    f"of the tokenizer ({self.tokenizer.vocab_size} tokens): set "
                    f"model.text_vocab_size={self.tokenizer.vocab_size}"
                )
        # Random-initialised encoders are built in one compiled program (see model_init).
        elif self.settings.random_weights:
            holder = {}

            def build():
                encoder, tokenizer = build_text_encoder(self.settings, rngs=nnx.Rngs(self.seed))
                holder["tokenizer"] = tokenizer
                return encoder

            self.encoder = init_module(build)
            self.tokenizer = holder["tokenizer"]
        else:
            self.encoder, self.tokenizer = build_text_encoder(
                self.settings, rngs=nnx.Rngs(self.seed)
            )

    @property
    def trained(self) -> bool:
        """Whether the model trains its text encoder (and so reads token ids)."""
        return self.text_encoder != "frozen"

    def features(self, keys, texts, cache_path) -> np.ndarray:
        """The model's text input for ``texts`` (loaded from ``cache_path`` when it matches):
        [N, F] float32 features, or [N, context_length] int32 token ids for a trained encoder
        (cached beside, as ``<name>_tokens.npz``)."""
        if self.trained:
            path = pathlib.Path(cache_path)
            path = path.with_name(f"{path.stem}_tokens{path.suffix}")
            cache = cache_text_tokens(path, list(keys), list(texts), self.tokenizer)
            return np.asarray(cache.features, np.int32)
        cache = cache_text_features(
            cache_path,
            list(keys),
            list(texts),
            self.encoder,
            self.tokenizer,
            batch_size=self.settings.batch_size,
        )
        return np.asarray(cache.features, np.float32)

    def encode(self, texts, *, batch_size: int | None = None) -> np.ndarray:
        """The model's text input for ``texts``, uncached (prediction on new frames)."""
        if self.trained:
            return self.tokenizer.encode_batch(list(texts)).astype(np.int32)
        return encode_texts(
            self.encoder,
            self.tokenizer,
            list(texts),
            batch_size=batch_size or self.settings.batch_size,
        )


def add_text_features(
    arrays: dict,
    *,
    split: str,
    featurizer: TextFeaturizer | None,
    use_caption: bool,
    use_depth: bool,
    cache_dir: str | pathlib.Path | None = None,
) -> dict:
    """``arrays`` plus ``text`` ([N] str) and ``text_feature`` (models with text only): [N, F]
    features, or [N, T] int32 token ids for a trained text encoder (`TextFeaturizer`)."""
    out = dict(arrays)
    if featurizer is None:
        return out
    texts = combined_texts(
        arrays, use_caption=use_caption, use_depth=use_depth, tokenizer=featurizer.tokenizer
    )
    cache_dir = pathlib.Path(cache_dir) if cache_dir else default_cache_dir()
    name = cache_key(
        {
            "split": split,
            "texts": texts[:3],
            "n": len(texts),
            "td": use_caption,
            "dd": use_depth,
            "preset": featurizer.settings.preset,
        }
    )
    keys = [f"{split}/{i}" for i in range(len(texts))]
    out["text"] = np.asarray(texts, dtype=str)
    out["text_feature"] = featurizer.features(keys, texts, cache_dir / f"text_{name}.npz")
    return out


#: Text encoder presets of published, pre-trained encoders: random weights for one of them are
#: a choice to state (``text.weights=random``), never a default to fall back on.
PRETRAINED_PRESETS = ("rn50", "vit_b32")


def check_text_weights(config) -> None:
    """Refuses to train a text model with a pre-trained preset's encoder left random.

    Without ``text.weights`` the ``paper`` preset's RN50 would be randomly initialised, and
    Table 6 rows 4 and 5 would train on features that carry no meaning, silently. The
    ``tiny`` encoder (tests, the CPU presets) is random by design and passes. Run before
    training only: a run an earlier version trained that way stays readable and evaluable.

    Args:
        config: an ``ExperimentConfig``.

    Raises:
        InputError: the model reads text (use_td or use_dd), ``text.preset`` is "rn50" or
            "vit_b32" and ``text.weights`` is unset.
    """
    text = config.text
    if config.model.text_encoder_trained:
        return  # the encoder is the model's own (checked by the ExperimentConfig)
    if config.model.uses_text and text.weights is None and text.preset in PRETRAINED_PRESETS:
        raise InputError(
            f"text.weights is not set: the {text.preset!r} text encoder would be randomly "
            f"initialised for a model that reads text (use_td={config.model.use_td}, "
            f"use_dd={config.model.use_dd}); pass text.weights=PATH to its CLIP checkpoint "
            "(with text.tokenizer=PATH/bpe_simple_vocab_16e6.txt.gz unless the vocabulary lies "
            "beside it), or text.weights=random to train with random weights on purpose"
        )


def make_featurizer(config) -> TextFeaturizer | None:
    """The text featurizer of an ``ExperimentConfig`` (None for models without text)."""
    if not config.model.uses_text:
        return None
    return TextFeaturizer(
        config.text,
        seed=config.seed,
        text_encoder=config.model.text_encoder,
        vocab_size=config.model.text_vocab_size,
    )
