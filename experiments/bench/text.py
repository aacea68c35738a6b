"""Benchmark of the language-prior path: tokenizer throughput, CLIP encoder latency, descriptions.

    python -m experiments.bench.text [--repeats 10] [--skip-encoder]

Prints one JSON object:
  tokenizer_sentences_per_s: {bundled, clip}  encode_batch on 2048 T_combined-style texts
  encoder_rn50_ms_per_batch8: jitted rn50 text encoder forward, batch 8 x 77 tokens
  describe_and_caption_ms_per_frame: describe_scene (objects, depth sentences, caption,
      T_combined with CLIP's vocabulary) on a 375 x 1242 synthetic street frame with 16 objects
All timings are medians over `--repeats` runs after one warm-up run.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import time

import jax
import numpy as np
from flax import nnx

from ed_jax import cli
from ed_jax.text import (
    SceneCaptioner,
    TextEncoder,
    depth_sentences,
    describe_objects,
    describe_scene,
    load_tokenizer,
    make_encode_fn,
)

CLIP_MERGES = (
    pathlib.Path(__file__).resolve().parents[3]
    / "shared"
    / "models"
    / "clip_tokenizer"
    / "bpe_simple_vocab_16e6.txt.gz"
)


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up (compilation, caches)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def street_frame(seed: int = 0):
    """A 375 x 1242 street: road, sky, trees, 12 cars and 4 people at random depths."""
    rng = np.random.default_rng(seed)
    height, width = 375, 1242
    labels = np.full((height, width), 23, np.uint8)
    labels[200:] = 7
    labels[100:200, :300] = 21
    depth = np.zeros((height, width), np.float32)
    depth[200:] = np.linspace(40.0, 4.0, height - 200)[:, None]
    for k in range(16):
        class_id = 26 if k < 12 else 24
        top, left = int(rng.integers(150, 300)), int(rng.integers(0, width - 80))
        labels[top : top + 40, left : left + 60] = class_id
        depth[top : top + 40, left : left + 60] = rng.uniform(3.0, 70.0)
    return labels, depth


def texts_for_tokenizer(count: int) -> list[str]:
    labels, depth = street_frame()
    caption = SceneCaptioner().caption(labels)
    sentences = depth_sentences(describe_objects(depth, labels))
    return [" ".join([caption, *sentences[k % 4 : k % 4 + 2]]) for k in range(count)]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=cli.positive_int, default=10)
    parser.add_argument("--skip-encoder", action="store_true")
    args = parser.parse_args(argv)

    result: dict = {
        "cpu_count": os.cpu_count(),
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "repeats": args.repeats,
    }

    texts = texts_for_tokenizer(2048)
    tokenizers = {"bundled": load_tokenizer()}
    if CLIP_MERGES.is_file():
        tokenizers["clip"] = load_tokenizer(CLIP_MERGES)
    result["tokenizer_sentences_per_s"] = {
        name: round(len(texts) / median_seconds(lambda t=tok: t.encode_batch(texts), args.repeats))
        for name, tok in tokenizers.items()
    }

    labels, depth = street_frame()
    tokenizer = tokenizers.get("clip", tokenizers["bundled"])

    def describe():
        return describe_scene(depth, labels, tokenizer=tokenizer).combined

    result["describe_and_caption_ms_per_frame"] = round(
        1000 * median_seconds(describe, args.repeats), 2
    )

    if not args.skip_encoder:
        encoder = TextEncoder("rn50", rngs=nnx.Rngs(0))
        encode = make_encode_fn(encoder)
        tokens = tokenizer.encode_batch(texts[:8])
        result["encoder_rn50_ms_per_batch8"] = round(
            1000 * median_seconds(lambda: encode(tokens).block_until_ready(), args.repeats), 2
        )
    print(json.dumps(result))


if __name__ == "__main__":
    cli.run(main)
