"""Imports real CLIP text-encoder weights into `TextEncoder`, without PyTorch.

Two checkpoint layouts are understood:

* OpenAI / open_clip state dicts (a whole CLIP model or its text tower), saved
  as `.safetensors` or `.npz`: `token_embedding.weight`, `positional_embedding`,
  `transformer.resblocks.{i}.{ln_1,attn.in_proj_weight,attn.in_proj_bias,
  attn.out_proj,ln_2,mlp.c_fc,mlp.c_proj}`, `ln_final`, `text_projection`.
* Hugging Face `CLIPTextModelWithProjection` (or `CLIPModel`) `save_pretrained`
  folders or their `model.safetensors` (+ `config.json` for heads, activation,
  LayerNorm epsilon and end-of-text id).

Image-tower keys (`visual.*`, `vision_model.*`, ...) are ignored. Any other key
that is missing, unexpected or of the wrong shape raises a `ValueError` naming it.
PyTorch's Linear stores [out, in] weights; Flax kernels are [in, out], hence the
transposes. PyTorch pickles (`.bin`, `.pt`) are refused: convert them to
safetensors first (loading pickles runs arbitrary code).
"""

from __future__ import annotations

import json
import pathlib
import re

import jax.numpy as jnp
import numpy as np
from flax import nnx

from ed_jax.errors import InputError
from ed_jax.text.text_encoder import TextEncoder, TextEncoderConfig, text_encoder_config

# Keys of the image tower and of CLIP's contrastive head: present in whole-model
# checkpoints, irrelevant for the text encoder.
_IGNORED = re.compile(
    r"^(visual\.|vision_model\.|visual_projection\.|logit_scale$|logit_bias$|input_resolution$"
    r"|context_length$|vocab_size$|attn_mask$|text_model\.embeddings\.position_ids$)"
)
_OPENAI_BLOCK = re.compile(r"^transformer\.resblocks\.(\d+)\.(.+)$")
_HF_BLOCK = re.compile(r"^text_model\.encoder\.layers\.(\d+)\.(.+)$")


def _read_safetensors(path: pathlib.Path) -> dict[str, np.ndarray]:
    from safetensors import safe_open

    out = {}
    with safe_open(str(path), framework="numpy") as handle:
        for key in handle.keys():
            try:
                out[key] = handle.get_tensor(key)
            except (TypeError, ValueError):
                # bfloat16 & co.: NumPy lacks the dtype, JAX has it.
                with safe_open(str(path), framework="flax") as flax_handle:
                    out[key] = np.asarray(flax_handle.get_tensor(key), dtype=np.float32)
    return out


def read_checkpoint(path: str | pathlib.Path) -> tuple[dict[str, np.ndarray], dict]:
    """Reads a checkpoint's tensors and, for Hugging Face folders, its text config.

    Args:
        path: `.safetensors` file, `.npz` file, or a Hugging Face model folder
            (`model.safetensors` or sharded `model.safetensors.index.json`, `config.json`).

    Returns:
        (tensors by name, Hugging Face text config dict or {}).
    """
    path = pathlib.Path(path)
    if not path.exists():
        raise InputError(f"path: checkpoint not found: {str(path)!r}")
    config: dict = {}
    if path.is_dir():
        config_path = path / "config.json"
        if config_path.is_file():
            config = json.loads(config_path.read_text())
            config = config.get("text_config", config)  # CLIPModel nests the text config
        index = path / "model.safetensors.index.json"
        if (path / "model.safetensors").is_file():
            files = [path / "model.safetensors"]
        elif index.is_file():
            files = sorted({path / f for f in json.loads(index.read_text())["weight_map"].values()})
        else:
            raise InputError(
                f"path: folder {str(path)!r} has no model.safetensors(.index.json); "
                "PyTorch .bin checkpoints must be converted to safetensors first"
            )
        tensors = {}
        for file in files:
            tensors.update(_read_safetensors(file))
        return tensors, config
    if path.suffix == ".safetensors":
        config_path = path.with_name("config.json")
        if config_path.is_file():
            config = json.loads(config_path.read_text())
            config = config.get("text_config", config)
        return _read_safetensors(path), config
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as archive:
            return {key: archive[key] for key in archive.files}, config
    raise InputError(
        f"path: unsupported checkpoint {str(path)!r}: use .safetensors, .npz or a Hugging Face "
        "folder (PyTorch pickles are not loaded; convert them with safetensors.torch.save_file)"
    )


def _strip_prefix(tensors: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    # DataParallel checkpoints prefix every key with "module.".
    if tensors and all(key.startswith("module.") for key in tensors):
        return {key[len("module.") :]: value for key, value in tensors.items()}
    return tensors


def _linear(out: dict, name: str, weight: np.ndarray | None, bias: np.ndarray | None):
    # A missing source tensor (None) is already recorded as missing; skip it here.
    if weight is not None:
        out[f"{name}.kernel"] = np.asarray(weight).T
    if bias is not None:
        out[f"{name}.bias"] = np.asarray(bias)


class _Keys:
    """Pops tensors by name, remembering what was missing."""

    def __init__(self, tensors):
        self.tensors = dict(tensors)
        self.missing: list[str] = []

    def pop(self, key):
        if key not in self.tensors:
            self.missing.append(key)
            return None
        return self.tensors.pop(key)


def _layer_count(tensors, pattern) -> int:
    indices = {int(m.group(1)) for key in tensors if (m := pattern.match(key))}
    return max(indices) + 1 if indices else 0


def _convert_block(keys: _Keys, out: dict, i: int, names: dict[str, str], src: str):
    for dst_ln, src_ln in (("ln_1", names["ln_1"]), ("ln_2", names["ln_2"])):
        out[f"resblocks.{i}.{dst_ln}.scale"] = keys.pop(f"{src}{src_ln}.weight")
        out[f"resblocks.{i}.{dst_ln}.bias"] = keys.pop(f"{src}{src_ln}.bias")
    for dst, name in (("mlp.c_fc", names["c_fc"]), ("mlp.c_proj", names["c_proj"])):
        _linear(
            out,
            f"resblocks.{i}.{dst}",
            keys.pop(f"{src}{name}.weight"),
            keys.pop(f"{src}{name}.bias"),
        )


def openai_to_canonical(tensors: dict[str, np.ndarray]) -> tuple[dict, list[str], list[str]]:
    """OpenAI/open_clip names -> `TextEncoder` parameter paths.

    Returns:
        (parameters by path with Flax layouts, missing keys, unexpected keys).
    """
    keys = _Keys(tensors)
    out = {
        "token_embedding.embedding": keys.pop("token_embedding.weight"),
        "positional_embedding": keys.pop("positional_embedding"),
        "ln_final.scale": keys.pop("ln_final.weight"),
        "ln_final.bias": keys.pop("ln_final.bias"),
        "text_projection": keys.pop("text_projection"),
    }
    names = {"ln_1": "ln_1", "ln_2": "ln_2", "c_fc": "mlp.c_fc", "c_proj": "mlp.c_proj"}
    for i in range(_layer_count(tensors, _OPENAI_BLOCK)):
        src = f"transformer.resblocks.{i}."
        _convert_block(keys, out, i, names, src)
        in_weight = keys.pop(src + "attn.in_proj_weight")  # [3W, W]: q, k, v stacked
        in_bias = keys.pop(src + "attn.in_proj_bias")
        if in_weight is not None and in_bias is not None:
            for name, w, b in zip(
                ("q_proj", "k_proj", "v_proj"),
                np.split(in_weight, 3),
                np.split(in_bias, 3),
                strict=True,
            ):
                _linear(out, f"resblocks.{i}.attn.{name}", w, b)
        _linear(
            out,
            f"resblocks.{i}.attn.out_proj",
            keys.pop(src + "attn.out_proj.weight"),
            keys.pop(src + "attn.out_proj.bias"),
        )
    return _finish(out, keys)


def hf_to_canonical(tensors: dict[str, np.ndarray]) -> tuple[dict, list[str], list[str]]:
    """Hugging Face CLIP names -> `TextEncoder` parameter paths (see `openai_to_canonical`)."""
    keys = _Keys(tensors)
    projection = keys.pop("text_projection.weight")  # nn.Linear: [out, W]
    out = {
        "token_embedding.embedding": keys.pop("text_model.embeddings.token_embedding.weight"),
        "positional_embedding": keys.pop("text_model.embeddings.position_embedding.weight"),
        "ln_final.scale": keys.pop("text_model.final_layer_norm.weight"),
        "ln_final.bias": keys.pop("text_model.final_layer_norm.bias"),
        "text_projection": None if projection is None else projection.T,
    }
    names = {"ln_1": "layer_norm1", "ln_2": "layer_norm2", "c_fc": "mlp.fc1", "c_proj": "mlp.fc2"}
    for i in range(_layer_count(tensors, _HF_BLOCK)):
        src = f"text_model.encoder.layers.{i}."
        _convert_block(keys, out, i, names, src)
        for name in ("q_proj", "k_proj", "v_proj", "out_proj"):
            _linear(
                out,
                f"resblocks.{i}.attn.{name}",
                keys.pop(f"{src}self_attn.{name}.weight"),
                keys.pop(f"{src}self_attn.{name}.bias"),
            )
    return _finish(out, keys)


def _finish(out: dict, keys: _Keys):
    out = {key: np.asarray(value) for key, value in out.items() if value is not None}
    unexpected = sorted(key for key in keys.tensors if not _IGNORED.match(key))
    return out, keys.missing, unexpected


def checkpoint_layout(tensors: dict[str, np.ndarray]) -> str:
    """Layout of a checkpoint from its key names: "openai" or "huggingface"."""
    if "token_embedding.weight" in tensors or any(_OPENAI_BLOCK.match(k) for k in tensors):
        return "openai"
    if any(key.startswith("text_model.") for key in tensors):
        return "huggingface"
    sample = sorted(tensors)[:5]
    raise InputError(
        f"checkpoint holds no CLIP text encoder (no 'token_embedding.weight' or "
        f"'text_model.*' key); first keys: {sample}"
    )


def canonical_parameters(tensors: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Checkpoint tensors -> `TextEncoder` parameters by path; `ValueError` naming bad keys."""
    tensors = _strip_prefix(tensors)
    layout = checkpoint_layout(tensors)
    convert = openai_to_canonical if layout == "openai" else hf_to_canonical
    params, missing, unexpected = convert(tensors)
    if missing:
        raise InputError(f"{layout} checkpoint is missing text-encoder keys: {missing}")
    if unexpected:
        raise InputError(f"{layout} checkpoint has unexpected text-encoder keys: {unexpected}")
    return params


def infer_config(params: dict[str, np.ndarray], hf_config: dict | None = None) -> TextEncoderConfig:
    """The `TextEncoderConfig` that the parameters (and a Hugging Face config) describe.

    Head count is not visible in the shapes: Hugging Face's `num_attention_heads` is
    used when given, otherwise OpenAI's rule heads = width / 64.
    """
    hf_config = hf_config or {}
    vocab_size, width = params["token_embedding.embedding"].shape
    layers = 1 + max(int(k.split(".")[1]) for k in params if k.startswith("resblocks."))
    hidden = params["resblocks.0.mlp.c_fc.kernel"].shape[1]
    if hidden % width:
        raise InputError(f"MLP width {hidden} is not a multiple of the model width {width}")
    activation = hf_config.get("hidden_act", "quick_gelu")
    if activation not in ("quick_gelu", "gelu"):
        raise InputError(f"hidden_act {activation!r} is not supported (quick_gelu or gelu)")
    eos = hf_config.get("eos_token_id")
    return TextEncoderConfig(
        vocab_size=int(vocab_size),
        context_length=int(params["positional_embedding"].shape[0]),
        width=int(width),
        layers=int(layers),
        heads=int(hf_config.get("num_attention_heads", max(1, width // 64))),
        output_dim=int(params["text_projection"].shape[1]),
        mlp_ratio=int(hidden // width),
        activation=activation,
        layer_norm_eps=float(hf_config.get("layer_norm_eps", 1e-5)),
        # Hugging Face's legacy configs (eos_token_id == 2) pool at argmax as OpenAI does.
        eot_token_id=None if eos in (None, 2) else int(eos),
    )


def _names(names: list[str], limit: int = 8) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" ... ({len(names) - limit} more)" if len(names) > limit else "")


def _layers(names) -> int:
    return len({name.split(".")[1] for name in names if name.startswith("resblocks.")})


def assign_parameters(encoder: TextEncoder, params: dict[str, np.ndarray]) -> None:
    """Writes parameters (by path) into an encoder in place, checking names and shapes."""
    flat = nnx.to_flat_state(nnx.state(encoder, nnx.Param))
    expected = {".".join(map(str, path)): variable for path, variable in flat}
    if _layers(params) != _layers(expected):
        raise InputError(
            f"checkpoint has {_layers(params)} transformer layers, the encoder "
            f"({encoder.config.width} wide) has {_layers(expected)}"
        )
    missing = sorted(set(expected) - set(params))
    unexpected = sorted(set(params) - set(expected))
    if missing or unexpected:
        raise InputError(
            f"parameters do not match the encoder: missing [{_names(missing)}], "
            f"unexpected [{_names(unexpected)}]"
        )
    for name, variable in expected.items():
        value = params[name]
        if tuple(value.shape) != tuple(variable.shape):
            raise InputError(
                f"parameter {name!r} has shape {tuple(value.shape)}, the encoder expects "
                f"{tuple(variable.shape)}"
            )
        variable.set_value(jnp.asarray(value, dtype=jnp.float32))


def load_text_encoder(
    path: str | pathlib.Path, *, preset: str | TextEncoderConfig | None = None, **overrides
) -> TextEncoder:
    """Builds a `TextEncoder` from a real CLIP checkpoint (no PyTorch needed).

    Args:
        path: OpenAI/open_clip `.safetensors`/`.npz` state dict, or a Hugging Face
            `CLIPTextModelWithProjection`/`CLIPModel` folder or `model.safetensors`.
        preset: optional preset or config the checkpoint must match (e.g. "rn50");
            by default the config is read off the checkpoint.
        **overrides: config fields to set (e.g. `heads=8` for a non-standard model).

    Returns:
        The encoder with the checkpoint's weights (float32).

    Raises:
        ValueError: a key is missing or unexpected, or a shape differs, naming it.
    """
    tensors, hf_config = read_checkpoint(path)
    params = canonical_parameters(tensors)
    if preset is None:
        config = text_encoder_config(infer_config(params, hf_config), **overrides)
    else:
        config = text_encoder_config(preset, **overrides)
    # Abstract construction: no time spent drawing random weights that are replaced anyway.
    encoder = nnx.eval_shape(lambda: TextEncoder(config, rngs=nnx.Rngs(0)))
    assign_parameters(encoder, params)
    return encoder


def load_text_encoder_weights(encoder: TextEncoder, path: str | pathlib.Path) -> None:
    """Loads a checkpoint into an existing encoder in place (shapes must match)."""
    tensors, _ = read_checkpoint(path)
    assign_parameters(encoder, canonical_parameters(tensors))


def save_openai_npz(encoder: TextEncoder, path: str | pathlib.Path) -> None:
    """Saves an encoder as an OpenAI-layout `.npz` state dict (readable by `load_text_encoder`)."""
    flat = nnx.to_flat_state(nnx.state(encoder, nnx.Param))
    params = {".".join(map(str, p)): np.asarray(v[...]) for p, v in flat}
    out = {
        "token_embedding.weight": params["token_embedding.embedding"],
        "positional_embedding": params["positional_embedding"],
        "ln_final.weight": params["ln_final.scale"],
        "ln_final.bias": params["ln_final.bias"],
        "text_projection": params["text_projection"],
    }
    for i in range(encoder.config.layers):
        src, dst = f"resblocks.{i}.", f"transformer.resblocks.{i}."
        for ln in ("ln_1", "ln_2"):
            out[f"{dst}{ln}.weight"] = params[f"{src}{ln}.scale"]
            out[f"{dst}{ln}.bias"] = params[f"{src}{ln}.bias"]
        names = ("q_proj", "k_proj", "v_proj")
        out[f"{dst}attn.in_proj_weight"] = np.concatenate(
            [params[f"{src}attn.{n}.kernel"].T for n in names]
        )
        out[f"{dst}attn.in_proj_bias"] = np.concatenate(
            [params[f"{src}attn.{n}.bias"] for n in names]
        )
        for name, torch_name in (
            ("attn.out_proj", "attn.out_proj"),
            ("mlp.c_fc", "mlp.c_fc"),
            ("mlp.c_proj", "mlp.c_proj"),
        ):
            out[f"{dst}{torch_name}.weight"] = params[f"{src}{name}.kernel"].T
            out[f"{dst}{torch_name}.bias"] = params[f"{src}{name}.bias"]
    np.savez(path, **out)
