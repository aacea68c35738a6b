"""Text features for training: encoder settings, batched encoding, per-example cache.

With a frozen encoder (the paper's setting: a pre-trained CLIP text encoder
feeds the text VAE) the feature of an example never changes, so it is computed
once per example and cached in an `.npz` keyed by example id; training then
reads [B, 1024] features instead of running a 12-layer transformer each step.
A fine-tuned encoder (`frozen=False`) must run inside the train step instead.

Weights and vocabulary are one unit: a CLIP checkpoint is tokenised with CLIP's vocabulary
(`resolve_tokenizer` finds it), and `build_text_encoder` refuses a vocabulary the weights
were not trained with, naming both files.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import pathlib
import zipfile
from collections.abc import Callable, Sequence

import jax
import numpy as np
from flax import nnx

from ed_jax.atomic_file import atomic_file
from ed_jax.errors import InputError
from ed_jax.text.clip_weights import load_text_encoder
from ed_jax.text.text_encoder import TEXT_ENCODER_PRESETS, TextEncoder
from ed_jax.text.tokenizer import (
    CLIP_VOCAB_SIZE,
    CLIP_VOCABULARY_SHA256,
    OPENAI_MERGES_FILENAME,
    ClipTokenizer,
    find_vocabulary,
    load_tokenizer,
    vocabulary_sha256,
)

#: ``weights`` value that asks for a randomly initialised encoder on purpose.
RANDOM_WEIGHTS = "random"
#: Environment variable naming CLIP's vocabulary (a file or folder `load_tokenizer` reads),
#: used for a CLIP checkpoint when ``tokenizer`` is not set and none lies beside the weights.
CLIP_TOKENIZER_ENV = "ED_JAX_CLIP_TOKENIZER"


@dataclasses.dataclass(frozen=True, kw_only=True)
class TextEncoderSettings:
    """How the text branch gets its features (read by the training code).

    Attributes:
        preset: encoder preset ("rn50" for the paper, "vit_b32", "tiny").
        weights: CLIP checkpoint path (see `load_text_encoder`); "random" = random
            initialisation on purpose (tests, fine-tuning from scratch); None = not given
            (random as well, but training a text model with a pre-trained preset, "rn50" or
            "vit_b32", refuses it: `ed_jax.text.featurizer.check_text_weights`).
        tokenizer: vocabulary path (see `load_tokenizer`). None: with a checkpoint, CLIP's
            vocabulary (`resolve_tokenizer`: beside the weights, else
            ``$ED_JAX_CLIP_TOKENIZER``; an error when neither has it); with random weights,
            the bundled one.
        frozen: True = the encoder is not trained and features may be cached;
            False = fine-tuned with the text step.
        batch_size: texts per batch when precomputing features.
    """

    preset: str = "rn50"
    weights: str | None = None
    tokenizer: str | None = None
    frozen: bool = True
    batch_size: int = 64

    def __post_init__(self):
        if self.preset not in TEXT_ENCODER_PRESETS:
            raise InputError(
                f"preset must be one of {sorted(TEXT_ENCODER_PRESETS)}, got {self.preset!r}"
            )
        if not isinstance(self.frozen, bool):
            raise InputError(f"frozen must be a bool, got {self.frozen!r}")
        if self.batch_size < 1:
            raise InputError(f"batch_size must be >= 1, got {self.batch_size!r}")

    @property
    def random_weights(self) -> bool:
        """Whether the encoder is randomly initialised (no checkpoint is read)."""
        return self.weights is None or self.weights == RANDOM_WEIGHTS

    @property
    def cache_features(self) -> bool:
        """Whether features can be precomputed once (only for a frozen encoder)."""
        return self.frozen


def resolve_tokenizer(settings: TextEncoderSettings) -> str | None:
    """The vocabulary path the settings mean (None = the bundled vocabulary).

    An explicit ``tokenizer`` is used as given. A checkpoint without one needs CLIP's
    vocabulary, looked for beside the weights (a Hugging Face folder's own `tokenizer.json`
    or `vocab.json` + `merges.txt`, or `bpe_simple_vocab_16e6.txt.gz` in the checkpoint's
    folder), then in ``$ED_JAX_CLIP_TOKENIZER``. Random weights use the bundled vocabulary.

    Raises:
        InputError: a checkpoint is given and no vocabulary is found, saying what to pass.
    """
    if settings.tokenizer is not None:
        return settings.tokenizer
    if settings.random_weights:
        return None
    weights = pathlib.Path(settings.weights)
    folder = weights if weights.is_dir() else weights.parent
    beside = find_vocabulary(folder)
    if beside is not None:
        return str(beside)
    if os.environ.get(CLIP_TOKENIZER_ENV):
        return os.environ[CLIP_TOKENIZER_ENV]
    raise InputError(
        f"text.weights {settings.weights!r} needs the vocabulary it was trained with (CLIP's, "
        f"for a CLIP checkpoint), and none was given or found: pass "
        f"text.tokenizer=PATH/{OPENAI_MERGES_FILENAME} (a Hugging Face tokenizer.json or "
        f"vocab.json + merges.txt folder works too), set ${CLIP_TOKENIZER_ENV} to it, or put "
        f"it in {str(folder)!r} beside the weights"
    )


def check_vocabulary(
    tokenizer: ClipTokenizer, encoder: TextEncoder, settings: TextEncoderSettings
) -> None:
    """Raises unless the tokenizer is a vocabulary the encoder's weights can read.

    For a checkpoint the vocabulary must be the one it was trained with: exactly as many
    token ids as its token embedding has rows, and, for a CLIP-sized embedding (49,408 rows,
    every CLIP text encoder), CLIP's own vocabulary (`CLIP_VOCABULARY_SHA256`), since a
    vocabulary of the same size that numbers tokens differently reads the wrong rows.
    Random weights accept any vocabulary that fits in the embedding.
    """
    rows = encoder.config.vocab_size
    source = tokenizer.source or str(settings.tokenizer)
    if settings.random_weights:
        if tokenizer.vocab_size > rows:
            raise InputError(
                f"tokenizer {source!r} has {tokenizer.vocab_size} tokens, more than the "
                f"encoder's vocab_size {rows}"
            )
        return
    if tokenizer.vocab_size != rows:
        raise InputError(
            f"text.tokenizer {source!r} ({tokenizer.vocab_size} tokens) is not the vocabulary "
            f"text.weights {settings.weights!r} was trained with (its token embedding has {rows} "
            f"rows); pass the checkpoint's own vocabulary"
            + (f" (CLIP's {OPENAI_MERGES_FILENAME})" if rows == CLIP_VOCAB_SIZE else "")
        )
    if rows == CLIP_VOCAB_SIZE:
        digest = vocabulary_sha256(tokenizer)
        if digest != CLIP_VOCABULARY_SHA256:
            raise InputError(
                f"text.tokenizer {source!r} is not CLIP's vocabulary (sha256 {digest[:12]}..., "
                f"CLIP's is {CLIP_VOCABULARY_SHA256[:12]}...), which text.weights "
                f"{settings.weights!r} (a CLIP text encoder, {rows} token rows) was trained "
                f"with; pass text.tokenizer=PATH/{OPENAI_MERGES_FILENAME}"
            )


def build_text_encoder(
    settings: TextEncoderSettings, *, rngs: nnx.Rngs
) -> tuple[TextEncoder, ClipTokenizer]:
    """The encoder and tokenizer the settings describe.

    Raises:
        InputError: a checkpoint without a vocabulary (`resolve_tokenizer`), a vocabulary the
            weights were not trained with (`check_vocabulary`), or another context length.
    """
    if settings.random_weights:
        encoder = TextEncoder(settings.preset, rngs=rngs)
    else:
        encoder = load_text_encoder(settings.weights, preset=settings.preset)
    tokenizer = load_tokenizer(resolve_tokenizer(settings))
    check_vocabulary(tokenizer, encoder, settings)
    if tokenizer.context_length != encoder.config.context_length:
        raise InputError(
            f"tokenizer context {tokenizer.context_length} != encoder context "
            f"{encoder.config.context_length}"
        )
    return encoder, tokenizer


def make_encode_fn(encoder: TextEncoder) -> Callable[[np.ndarray], jax.Array]:
    """A jitted `tokens [B, T] -> features [B, output_dim]` with the encoder's current weights."""
    graphdef, state = nnx.split(encoder)

    @jax.jit
    def encode(state, tokens):
        return nnx.merge(graphdef, state)(tokens)

    return lambda tokens: encode(state, tokens)


def encode_texts(
    encoder: TextEncoder,
    tokenizer: ClipTokenizer,
    texts: Sequence[str],
    *,
    batch_size: int = 64,
) -> np.ndarray:
    """Encodes texts with a frozen encoder, in fixed-size batches (one compilation).

    Args:
        encoder: the text encoder (not modified).
        tokenizer: its tokenizer.
        texts: N texts.
        batch_size: texts per batch; the last batch is padded and the padding dropped.

    Returns:
        float32 [N, output_dim] L2-normalised features.
    """
    if isinstance(texts, str):
        raise InputError(f"texts must be a sequence of strings, got the string {texts!r}")
    if batch_size < 1:
        raise InputError(f"batch_size must be >= 1, got {batch_size!r}")
    encode = make_encode_fn(encoder)
    out = np.zeros((len(texts), encoder.config.output_dim), np.float32)
    for start in range(0, len(texts), batch_size):
        chunk = list(texts[start : start + batch_size])
        tokens = tokenizer.encode_batch(chunk + [""] * (batch_size - len(chunk)))
        out[start : start + len(chunk)] = np.asarray(encode(tokens))[: len(chunk)]
    return out


def encoder_fingerprint(encoder: TextEncoder, tokenizer: ClipTokenizer) -> str:
    """SHA-256 of the encoder config, its weights and the tokenizer's vocabulary."""
    digest = hashlib.sha256(repr(encoder.config).encode())
    for path, variable in nnx.to_flat_state(nnx.state(encoder, nnx.Param)):
        digest.update(str(path).encode())
        digest.update(np.ascontiguousarray(np.asarray(variable[...])).tobytes())
    digest.update(tokenizer.backend.to_str().encode())
    return digest.hexdigest()


@dataclasses.dataclass(frozen=True)
class TextFeatureCache:
    """Cached text features, one row per example.

    Attributes:
        keys: example ids (e.g. image paths), [N] str.
        texts: the encoded texts, [N] str.
        features: float32 [N, output_dim].
        fingerprint: `encoder_fingerprint` of the encoder that produced them.
    """

    keys: np.ndarray
    texts: np.ndarray
    features: np.ndarray
    fingerprint: str

    def __post_init__(self):
        index = {str(key): row for row, key in enumerate(self.keys)}
        if len(index) != len(self.keys):
            raise InputError("keys must be unique example ids")
        object.__setattr__(self, "_index", index)

    def lookup(self, keys: Sequence[str]) -> np.ndarray:
        """Features [len(keys), output_dim] of examples; `KeyError` naming an unknown key."""
        rows = []
        for key in keys:
            if key not in self._index:
                raise KeyError(f"no cached text feature for example {key!r}")
            rows.append(self._index[key])
        return self.features[rows]

    def save(self, path: str | pathlib.Path) -> None:
        """Writes an `.npz` (strings stored as Unicode arrays: readable without pickle).

        Written with `ed_jax.atomic_file`: a run killed while writing leaves the previous cache
        (or none), never a truncated one, and two runs writing the same cache do not interleave.
        """
        with atomic_file(path) as file:  # a file object: np.savez adds no ".npz" suffix
            np.savez(
                file,
                keys=np.asarray(self.keys, dtype=str),
                texts=np.asarray(self.texts, dtype=str),
                # Token ids (trained encoders' cache, `cache_text_tokens`) stay integers.
                features=self.features
                if np.issubdtype(self.features.dtype, np.integer)
                else self.features.astype(np.float32),
                fingerprint=np.asarray(self.fingerprint),
            )

    @classmethod
    def load(cls, path: str | pathlib.Path, *, fingerprint: str | None = None) -> TextFeatureCache:
        """Reads a cache; with `fingerprint`, a cache from another encoder raises `ValueError`."""
        with np.load(path, allow_pickle=False) as archive:
            cache = cls(
                keys=archive["keys"],
                texts=archive["texts"],
                features=archive["features"],
                fingerprint=str(archive["fingerprint"]),
            )
        if fingerprint is not None and cache.fingerprint != fingerprint:
            raise InputError(
                f"text feature cache {str(path)!r} was made by another encoder or tokenizer "
                f"(fingerprint {cache.fingerprint[:12]}..., expected {fingerprint[:12]}...)"
            )
        return cache


def cache_text_features(
    path: str | pathlib.Path,
    keys: Sequence[str],
    texts: Sequence[str],
    encoder: TextEncoder,
    tokenizer: ClipTokenizer,
    *,
    batch_size: int = 64,
) -> TextFeatureCache:
    """Loads the cache at `path` when it matches (same encoder, keys and texts), else builds it.

    Args:
        path: `.npz` file.
        keys: unique example ids.
        texts: the example texts (T_combined), aligned with `keys`.
        encoder, tokenizer: the frozen encoder and its tokenizer.
        batch_size: encoding batch size.

    Returns:
        The cache (also written to `path` when rebuilt).
    """
    return _load_or_build(
        path,
        keys,
        texts,
        encoder_fingerprint(encoder, tokenizer),
        lambda: encode_texts(encoder, tokenizer, texts, batch_size=batch_size),
    )


def _load_or_build(path, keys, texts, fingerprint: str, compute) -> TextFeatureCache:
    """The cache at ``path`` when it holds ``keys`` and ``texts`` under ``fingerprint``, else
    ``compute()`` ([N, ...] per text) written there and returned."""
    if len(keys) != len(texts):
        raise InputError(f"keys and texts must align, got {len(keys)} keys and {len(texts)} texts")
    path = pathlib.Path(path)
    if path.is_file():
        try:
            cache = TextFeatureCache.load(path)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            cache = None  # unreadable (e.g. truncated by an older version): rebuilt below
        if cache is not None and (
            cache.fingerprint == fingerprint
            and list(cache.keys) == list(keys)
            and list(cache.texts) == list(texts)
        ):
            return cache
    cache = TextFeatureCache(
        keys=np.asarray(list(keys), dtype=str),
        texts=np.asarray(list(texts), dtype=str),
        features=compute(),
        fingerprint=fingerprint,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    cache.save(path)
    return cache


def tokens_fingerprint(tokenizer: ClipTokenizer) -> str:
    """What determines a text's token ids: the vocabulary and the context length."""
    digest = hashlib.sha256(b"tokens")
    digest.update(tokenizer.backend.to_str().encode())
    digest.update(str(tokenizer.context_length).encode())
    return digest.hexdigest()


def cache_text_tokens(
    path: str | pathlib.Path, keys: Sequence[str], texts: Sequence[str], tokenizer: ClipTokenizer
) -> TextFeatureCache:
    """Token ids [N, context_length] int32 of ``texts``, cached at ``path`` like features are.

    A trained text encoder (``ModelConfig.text_encoder`` "finetune" or "embedding") runs in
    the train step, so its features cannot be cached; the token ids it reads depend on the
    tokenizer alone and are. The cache is a `TextFeatureCache` whose ``features`` are the ids.
    """
    return _load_or_build(
        path,
        keys,
        texts,
        tokens_fingerprint(tokenizer),
        lambda: tokenizer.encode_batch(list(texts)).astype(np.int32),
    )
