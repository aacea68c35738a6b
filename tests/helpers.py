"""Stand-ins shared by several test files: paths, tiny fake models, fake data.

Test files import these from here (``from tests.helpers import ...``), never from one
another; ``tests/conftest.py`` keeps only the environment setup and the fixtures. This module
is imported after conftest has set ``XLA_FLAGS`` (pytest loads conftest first; the child
processes of the kill-and-resume test get the variables from their parent).
"""

from __future__ import annotations

import importlib
import os
import pathlib
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

# --- Paths ---------------------------------------------------------------------------------

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED = REPO_ROOT.parent / "shared"


def require_shared(*parts: str) -> pathlib.Path:
    """Path under ../shared; skips when absent, fails when CI is set (CI always has it)."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        message = f"real sample data not found at {path} (the ../shared folder beside the checkout)"
        if os.environ.get("CI"):
            pytest.fail(message + "; CI must have it")
        pytest.skip(message)
    return path


def require_module(name: str):
    """Import `name` (torch, transformers: requirements-parity.lock); skips when absent, fails
    when CI is set (`make test` installs them, so a missing one is a broken install)."""
    try:
        return importlib.import_module(name)
    except ImportError as error:
        message = f"{name} is not installed (requirements-parity.lock): {error}"
        if os.environ.get("CI"):
            pytest.fail(message + "; CI must have it")
        pytest.skip(message, allow_module_level=True)  # also at a test module's import


# --- A stand-in for DepthModel (train steps, loop, checkpoints) ----------------------------

#: Stand-in image height and width, text feature size and latent size.
H, W, F, D = 8, 16, 6, 4


class _StandInTextVAE(nnx.Module):
    def __init__(self, *, rngs):
        self.mean = nnx.Linear(F, D, rngs=rngs)
        self.log_variance = nnx.Linear(F, D, rngs=rngs)

    def __call__(self, feature):
        mu, log_var = self.mean(feature), 0.1 * self.log_variance(feature)
        return mu, jnp.exp(0.5 * log_var), log_var


class StandInModel(nnx.Module):
    """Smallest module with DepthModel's container API (submodule names, two branches)."""

    def __init__(self, *, rngs):
        self.config = SimpleNamespace(latent_dim=D)
        self.text_vae = _StandInTextVAE(rngs=rngs)
        self.rgb_encoder = nnx.Conv(3, 4, (4, 4), strides=(4, 4), rngs=rngs)
        self.depth_encoder = nnx.Conv(1, 4, (4, 4), strides=(4, 4), rngs=rngs)
        self.fusion = nnx.Linear(8, 8, rngs=rngs)
        self.sampler = nnx.Linear(8 + 2 * D, D, rngs=rngs)
        self.decoder = nnx.Linear(D, 16, rngs=rngs)

    def _decode(self, z):
        b, h, w, _ = z.shape
        x = self.decoder(z).reshape(b, h, w, 4, 4).transpose(0, 1, 3, 2, 4)  # [B, h, 4, w, 4]
        return 10.0 * jnp.exp(0.1 * x.reshape(b, h * 4, w * 4))

    def text_prior(self, text_feature, batch_size):
        del batch_size  # DepthModel's uses it only without a text VAE
        return self.text_vae(text_feature)

    def text_branch(self, text_feature, key, embodied_depth=None):
        mu, sigma, log_var = self.text_vae(text_feature)
        eps = jax.random.normal(key, (text_feature.shape[0], H // 4, W // 4, D))
        depth = self._decode(mu[:, None, None] + eps * sigma[:, None, None])
        return depth, {"mu": mu, "log_var": log_var, "eps": eps}

    def image_branch(self, rgb, embodied_depth, mu, sigma, key=None):
        del key  # a point sampler: nothing to draw
        fused = self.fusion(
            jnp.concatenate(
                [self.rgb_encoder(rgb), self.depth_encoder(embodied_depth[..., None] / 80.0)], -1
            )
        )
        b, h, w, _ = fused.shape
        cond = jnp.broadcast_to(jnp.concatenate([mu, sigma], -1)[:, None, None], (b, h, w, 2 * D))
        eps = self.sampler(jnp.concatenate([fused, cond], -1))
        depth = self._decode(mu[:, None, None] + eps * sigma[:, None, None])
        return depth, {"eps": eps, "mu": mu}


def random_batch(
    seed: int = 0, batch_size: int = 4, *, height: int = H, width: int = W, features: int = F
) -> dict[str, np.ndarray]:
    """A host training batch of random values (the stand-in's sizes unless given).

    Returns:
      image [B, H, W, 3] uint8, depth and embodied_depth [B, H, W] metres (2–40),
      text_feature [B, features].
    """
    rng = np.random.default_rng(seed)
    return {
        "image": rng.integers(0, 255, (batch_size, height, width, 3), dtype=np.uint8),
        "depth": rng.uniform(2, 40, (batch_size, height, width)).astype(np.float32),
        "embodied_depth": rng.uniform(2, 40, (batch_size, height, width)).astype(np.float32),
        "text_feature": rng.normal(size=(batch_size, features)).astype(np.float32),
    }


def _to_host(x) -> np.ndarray:
    if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    return np.asarray(x)


def host_leaves(tree) -> list[np.ndarray]:
    """Every leaf of ``tree`` as a NumPy array (typed PRNG keys as their key data)."""
    return [_to_host(x) for x in jax.tree_util.tree_leaves(tree)]


def host_copy(tree):
    """``tree`` with every leaf copied to a NumPy array (survives donation of ``tree``)."""
    return jax.tree_util.tree_map(_to_host, tree)


def same_leaves(a, b) -> bool:
    """Whether two pytrees hold exactly equal leaves."""
    return all(np.array_equal(x, y) for x, y in zip(host_leaves(a), host_leaves(b), strict=True))


# --- A miniature KITTI manual-download folder (links to ../shared/data/kitti_samples) -------

DATE = "2011_09_26"
D23 = "2011_09_26_drive_0023_sync"
D00 = "2011_09_26_drive_0000_sync"


def link(source, target):
    """Symlink ``target`` -> ``source``, creating the parent folders."""
    target.parent.mkdir(parents=True, exist_ok=True)
    os.symlink(source, target)


def make_manual_dir(kitti_samples, tmp_path):
    """(root, split file) of the miniature manual folder of the KITTI Eigen builder.

    raw/ with per-file links, one annotated map, label maps; the split lists 4 frames.
    """
    raw = kitti_samples / "raw" / DATE
    root = tmp_path / "kitti"
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
        link(raw / name, root / "raw" / DATE / name)
    for frame in ("0000000000", "0000000001", "0000000002"):
        image = f"{D23}/image_02/data/{frame}.png"
        link(raw / image, root / "raw" / DATE / image)
        scan = f"{D23}/proj_depth/velodyne_raw/image_02/{frame}.png"
        link(raw / scan, root / "raw" / DATE / scan)
    link(
        raw / f"{D00}/image_02/data/0000000000.png",
        root / "raw" / DATE / D00 / "image_02" / "data" / "0000000000.png",
    )
    link(
        raw / f"{D00}/velodyne_points/data/0000000000.bin",
        root / "raw" / DATE / D00 / "velodyne_points" / "data" / "0000000000.bin",
    )
    # The samples have no annotated map: frame 0's projected scan (the same uint16 / 256
    # format) stands in for it, so the annotated reader runs on real KITTI bytes.
    link(
        raw / f"{D23}/proj_depth/velodyne_raw/image_02/0000000000.png",
        root
        / "data_depth_annotated"
        / "train"
        / D23
        / "proj_depth"
        / "groundtruth"
        / "image_02"
        / "0000000000.png",
    )
    labels = kitti_samples / "labels_espnetv2" / "raw" / DATE
    for drive, frame in (
        (D23, "0000000000"),
        (D23, "0000000001"),
        (D23, "0000000002"),
        (D00, "0000000000"),
    ):
        relative = f"{drive}/image_02/data/{frame}.png"
        link(labels / relative, root / "labels" / DATE / relative)
    lines = [
        f"{DATE}/{D23}/image_02/data/0000000000.png "
        f"{D23}/proj_depth/groundtruth/image_02/0000000000.png 721.5377",
        f"{DATE}/{D23}/image_02/data/0000000001.png "
        f"{D23}/proj_depth/groundtruth/image_02/0000000001.png 721.5377",
        f"{DATE}/{D00}/image_02/data/0000000000.png None 721.5377",
        f"{DATE}/{D23}/image_02/data/0000000002.png None 721.5377",
    ]
    split_file = tmp_path / "mini_test.txt"
    split_file.write_text("\n".join(lines))
    return root, split_file


# --- A random CLIP text tower in OpenAI's layout, and its NumPy reference -------------------

VOCAB, WIDTH, LAYERS, CONTEXT, OUT = 50, 128, 2, 12, 16  # width 128 -> OpenAI's rule gives 2 heads


def openai_state_dict(seed=0):
    """A random CLIP state dict in OpenAI's layout, with image-tower keys to be ignored."""
    rng = np.random.default_rng(seed)
    normal = lambda *shape: (0.1 * rng.standard_normal(shape)).astype(np.float32)
    sd = {
        "token_embedding.weight": normal(VOCAB, WIDTH),
        "positional_embedding": normal(CONTEXT, WIDTH),
        "ln_final.weight": 1 + normal(WIDTH),
        "ln_final.bias": normal(WIDTH),
        "text_projection": normal(WIDTH, OUT),
        "logit_scale": np.array(4.6, np.float32),
        "visual.conv1.weight": normal(4, 3, 2, 2),
    }
    for i in range(LAYERS):
        p = f"transformer.resblocks.{i}."
        sd |= {
            p + "ln_1.weight": 1 + normal(WIDTH),
            p + "ln_1.bias": normal(WIDTH),
            p + "attn.in_proj_weight": normal(3 * WIDTH, WIDTH),
            p + "attn.in_proj_bias": normal(3 * WIDTH),
            p + "attn.out_proj.weight": normal(WIDTH, WIDTH),
            p + "attn.out_proj.bias": normal(WIDTH),
            p + "ln_2.weight": 1 + normal(WIDTH),
            p + "ln_2.bias": normal(WIDTH),
            p + "mlp.c_fc.weight": normal(4 * WIDTH, WIDTH),
            p + "mlp.c_fc.bias": normal(4 * WIDTH),
            p + "mlp.c_proj.weight": normal(WIDTH, 4 * WIDTH),
            p + "mlp.c_proj.bias": normal(WIDTH),
        }
    return sd


def numpy_clip_text(sd, tokens, heads=2):
    """OpenAI's `encode_text`, written out in float64 NumPy from the state dict."""
    sd = {k: v.astype(np.float64) for k, v in sd.items()}

    def layer_norm(x, name):
        mean, var = x.mean(-1, keepdims=True), x.var(-1, keepdims=True)
        return (x - mean) / np.sqrt(var + 1e-5) * sd[name + ".weight"] + sd[name + ".bias"]

    batch, length = tokens.shape
    x = sd["token_embedding.weight"][tokens] + sd["positional_embedding"][:length]
    mask = np.triu(np.full((length, length), -np.inf), k=1)
    for i in range(LAYERS):
        p = f"transformer.resblocks.{i}."
        h = layer_norm(x, p + "ln_1")
        qkv = h @ sd[p + "attn.in_proj_weight"].T + sd[p + "attn.in_proj_bias"]
        q, k, v = (
            a.reshape(batch, length, heads, -1).transpose(0, 2, 1, 3) for a in np.split(qkv, 3, -1)
        )
        logits = q @ k.transpose(0, 1, 3, 2) / np.sqrt(q.shape[-1]) + mask
        weights = np.exp(logits - logits.max(-1, keepdims=True))
        weights /= weights.sum(-1, keepdims=True)
        attended = (weights @ v).transpose(0, 2, 1, 3).reshape(batch, length, -1)
        x = x + attended @ sd[p + "attn.out_proj.weight"].T + sd[p + "attn.out_proj.bias"]
        h = layer_norm(x, p + "ln_2") @ sd[p + "mlp.c_fc.weight"].T + sd[p + "mlp.c_fc.bias"]
        h = h / (1 + np.exp(-1.702 * h))
        x = x + h @ sd[p + "mlp.c_proj.weight"].T + sd[p + "mlp.c_proj.bias"]
    x = layer_norm(x, "ln_final")
    return x[np.arange(batch), tokens.argmax(-1)] @ sd["text_projection"]


def random_tokens(seed=1, batch=3):
    """[batch, CONTEXT] int32 token ids: start, random words, end of text, zero padding."""
    rng = np.random.default_rng(seed)
    tokens = np.zeros((batch, CONTEXT), np.int32)
    for row, length in enumerate(rng.integers(1, CONTEXT - 2, batch)):
        tokens[row, 0] = VOCAB - 2
        tokens[row, 1 : length + 1] = rng.integers(1, VOCAB - 2, length)
        tokens[row, length + 1] = VOCAB - 1  # end of text: the largest id, as in CLIP
    return tokens
