"""One-off conversion of a PyTorch CLIP checkpoint to safetensors (needs torch, once).

OpenAI publishes CLIP as TorchScript archives (`RN50.pt`) and open_clip as
pickled state dicts; ed_jax reads neither at run time (no PyTorch dependency,
and unpickling runs code). Convert once, on any machine with torch:

    pip install torch
    python -m ed_jax.text.convert_checkpoint RN50.pt clip_rn50_text.safetensors

then `ed_jax.text.load_text_encoder("clip_rn50_text.safetensors")`. Only the text
tower's tensors are written (with `--all`, every tensor). open_clip `.pt` files
are read with `torch.load(weights_only=True)`, which refuses arbitrary objects.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
from collections.abc import Sequence

from ed_jax.errors import InputError

_IMAGE_TOWER = re.compile(r"^(visual\.|vision_model\.|visual_projection\.)")


def read_torch_state_dict(path: str | pathlib.Path) -> dict:
    """Tensors of a TorchScript archive or a (weights-only) pickled state dict."""
    import torch

    path = str(path)
    try:
        state = torch.jit.load(path, map_location="cpu").state_dict()
    except RuntimeError:
        state = torch.load(path, map_location="cpu", weights_only=True)
        if isinstance(state, dict) and "state_dict" in state:  # open_clip training checkpoints
            state = state["state_dict"]
    if not isinstance(state, dict):
        raise InputError(f"path: {path!r} holds a {type(state).__name__}, not a state dict")
    if state and all(key.startswith("module.") for key in state):
        state = {key[len("module.") :]: value for key, value in state.items()}
    return state


def convert(src: str | pathlib.Path, dst: str | pathlib.Path, *, keep_all: bool = False) -> int:
    """Writes `src`'s (text) tensors as float32 safetensors at `dst`; returns the tensor count."""
    from safetensors.torch import save_file

    state = read_torch_state_dict(src)
    tensors = {
        key: value.detach().float().contiguous()
        for key, value in state.items()
        if keep_all or not _IMAGE_TOWER.match(key)
    }
    save_file(tensors, str(dst))
    return len(tensors)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("src", help="OpenAI .pt (TorchScript) or open_clip .pt/.bin state dict")
    parser.add_argument("dst", help="output .safetensors")
    parser.add_argument("--all", action="store_true", help="keep the image tower too")
    args = parser.parse_args(argv)
    count = convert(args.src, args.dst, keep_all=args.all)
    print(json.dumps({"dst": args.dst, "tensors": count}))


if __name__ == "__main__":
    main()
