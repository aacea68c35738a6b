"""Batched, jit-compiled inference over arrays: image-branch depth, text-branch depth, samples.

The computations are `DepthModel`'s own (``predict``, ``text_branch``, ``sample_depths``);
this module batches them. Every function merges the NNX graph with a train state inside
``jax.jit`` (one compilation per batch shape); inputs are padded to whole batches so the
last, partial batch reuses the same program.
"""

from __future__ import annotations

import jax
import numpy as np

from ed_jax.errors import InputError
from ed_jax.models.depth_model import rgb_to_unit
from ed_jax.train.train_state import merge_model


class Predictor:
    """Inference functions of one model graph.

    Args:
      graphdef: from ``create_train_state``.
      batch_size: fixed batch of the compiled programs.
    """

    def __init__(self, graphdef, batch_size: int = 8):
        if batch_size < 1:
            raise InputError(f"batch_size must be >= 1, got {batch_size}")
        self.batch_size = batch_size

        def image_depth(params, rest, image, embodied_depth, text_feature):
            model = merge_model(graphdef, params, rest)
            text = text_feature if model.config.uses_text else None
            return model.predict(rgb_to_unit(image), embodied_depth, text)

        def text_depth(params, rest, text_feature, embodied_depth, key):
            model = merge_model(graphdef, params, rest)
            return model.text_branch(text_feature, key, embodied_depth)[0]

        def samples(params, rest, image, embodied_depth, text_feature, key, num_samples):
            model = merge_model(graphdef, params, rest)
            out = model.sample_depths(
                key,
                num_samples,
                text_feature=text_feature if model.config.uses_text else None,
                rgb=rgb_to_unit(image),
                embodied_depth=embodied_depth,
            )
            return out.mean, out.std

        self._image = jax.jit(image_depth)
        self._text = jax.jit(text_depth)
        self._samples = jax.jit(samples, static_argnums=6)

    def _batches(self, *arrays):
        n = len(arrays[0])
        for start in range(0, n, self.batch_size):
            chunk = []
            for a in arrays:
                part = np.asarray(a[start : start + self.batch_size])
                pad = self.batch_size - len(part)
                if pad:
                    part = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)])
                chunk.append(part)
            yield start, min(n - start, self.batch_size), chunk

    def image_depth(self, state, arrays: dict) -> np.ndarray:
        """Image-branch depth [N, H, W] metres (arrays: image, embodied_depth, text_feature)."""
        n = len(arrays["image"])
        text = arrays.get("text_feature", np.zeros((n, 1), np.float32))
        out = []
        for _, count, (image, ed, tf) in self._batches(
            arrays["image"], arrays["embodied_depth"], text
        ):
            depth = self._image(state.params, state.rest, image, ed, tf)
            out.append(np.asarray(depth)[:count])
        return np.concatenate(out)

    def text_depth(
        self, state, text_feature: np.ndarray, key, embodied_depth: np.ndarray | None = None
    ) -> np.ndarray:
        """Text-branch depth [N, H, W] metres for models with a text VAE.

        ``key`` draws eps ~ N(0, I); None decodes the posterior mean z = mu (eps = 0): how
        much the sentences alone tell about depth. ``embodied_depth`` [N, H, W] metres is
        needed when the text branch has the embodied prior (``text_branch_prior``) and ignored
        otherwise.
        """
        n = len(text_feature)
        if embodied_depth is None:
            embodied_depth = np.zeros((n, 1, 1), np.float32)  # unused without the prior
        out = []
        for start, count, (tf, ed) in self._batches(text_feature, embodied_depth):
            batch_key = None if key is None else jax.random.fold_in(key, start)
            depth = self._text(state.params, state.rest, tf, ed, batch_key)
            out.append(np.asarray(depth)[:count])
        return np.concatenate(out)

    def uncertainty(self, state, arrays: dict, key, num_samples: int):
        """(mean, std) [N, H, W] of ``num_samples`` latent samples around the image's choice."""
        n = len(arrays["image"])
        text = arrays.get("text_feature", np.zeros((n, 1), np.float32))
        means, stds = [], []
        for start, count, (image, ed, tf) in self._batches(
            arrays["image"], arrays["embodied_depth"], text
        ):
            mean, std = self._samples(
                state.params, state.rest, image, ed, tf, jax.random.fold_in(key, start), num_samples
            )
            means.append(np.asarray(mean)[:count])
            stds.append(np.asarray(std)[:count])
        return np.concatenate(means), np.concatenate(stds)


def has_text(state) -> bool:
    """Whether the state holds text-VAE parameters."""
    return bool(jax.tree_util.tree_leaves(state.params["text"]))
