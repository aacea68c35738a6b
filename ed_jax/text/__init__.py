"""Language priors (paper §4.1): captions, per-object depth sentences, CLIP tokenizer and encoder.

Typical use::

    tokenizer = load_tokenizer("bpe_simple_vocab_16e6.txt.gz")  # CLIP's vocabulary
    encoder = load_text_encoder("clip_rn50_text.safetensors")  # real CLIP RN50 weights
    scene = describe_scene(scene_depth, labels, instances, tokenizer=tokenizer)
    features = encode_texts(encoder, tokenizer, [scene.combined])  # [1, 1024]
"""

from ed_jax.text.captions import Captioner, CaptionFiles, SceneCaptioner
from ed_jax.text.cityscapes_classes import CLASS_NAMES, OBJECT_CLASSES, class_name
from ed_jax.text.clip_weights import (
    load_text_encoder,
    load_text_encoder_weights,
    read_checkpoint,
    save_openai_npz,
)
from ed_jax.text.combined_text import combine_text, fit_sentences, split_sentences
from ed_jax.text.depth_descriptions import (
    DEPTH_TEMPLATE,
    ObjectDepth,
    depth_sentence,
    depth_sentences,
    describe_objects,
    ordinal,
)
from ed_jax.text.objects import ObjectRegion, segment_objects
from ed_jax.text.scene_text import SceneText, describe_scene
from ed_jax.text.text_encoder import (
    TEXT_ENCODER_PRESETS,
    TextEncoder,
    TextEncoderConfig,
    text_encoder_config,
)
from ed_jax.text.text_features import (
    TextEncoderSettings,
    TextFeatureCache,
    build_text_encoder,
    cache_text_features,
    cache_text_tokens,
    encode_texts,
    encoder_fingerprint,
    make_encode_fn,
)
from ed_jax.text.token_embedding import PooledTokenEmbedding
from ed_jax.text.tokenizer import CONTEXT_LENGTH, ClipTokenizer, clean_text, load_tokenizer

__all__ = [
    "CLASS_NAMES",
    "CONTEXT_LENGTH",
    "DEPTH_TEMPLATE",
    "OBJECT_CLASSES",
    "TEXT_ENCODER_PRESETS",
    "CaptionFiles",
    "Captioner",
    "ClipTokenizer",
    "ObjectDepth",
    "ObjectRegion",
    "PooledTokenEmbedding",
    "SceneCaptioner",
    "SceneText",
    "TextEncoder",
    "TextEncoderConfig",
    "TextEncoderSettings",
    "TextFeatureCache",
    "build_text_encoder",
    "cache_text_features",
    "cache_text_tokens",
    "class_name",
    "clean_text",
    "combine_text",
    "depth_sentence",
    "depth_sentences",
    "describe_objects",
    "describe_scene",
    "encode_texts",
    "encoder_fingerprint",
    "fit_sentences",
    "load_text_encoder",
    "load_text_encoder_weights",
    "load_tokenizer",
    "make_encode_fn",
    "ordinal",
    "read_checkpoint",
    "save_openai_npz",
    "segment_objects",
    "split_sentences",
    "text_encoder_config",
]
