"""Export a trained run's inference function to StableHLO or ONNX.

``python -m experiments.export --checkpoint DIR --format stablehlo|onnx --out FILE``

Inputs of the exported function: ``image`` uint8 [B, H, W, 3] at the model's image size,
``embodied_depth`` float32 [B, H, W] metres and, for models with text, ``text_feature``
float32 [B, F]; output ``depth`` float32 [B, H, W] metres. B is symbolic (any batch size).
``FILE.json`` beside the model lists the inputs, the image size, max depth, whether text is
needed, the checkpoint step and the run's config (see ``ed_jax.export``).
StableHLO files load back with ``ed_jax.export.load_stablehlo(FILE)``; ONNX files run in
onnxruntime (``examples/onnx_predict.py``). ONNX needs jax2onnx, installed with
``pip install onnx==1.23.2 onnx-ir==1.2.0 && pip install --no-deps jax2onnx==0.17.1``.
"""

from __future__ import annotations

import argparse
import pathlib

from ed_jax import cli
from ed_jax.errors import InputError
from ed_jax.export import FORMATS, export, sidecar_path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", required=True, help="training workdir")
    parser.add_argument("--format", required=True, help=" or ".join(FORMATS))
    parser.add_argument("--out", required=True, help="the exported model file")
    args = parser.parse_args(argv)
    # Every flag is checked before the checkpoint is restored (seconds of compiling).
    if args.format not in FORMATS:
        raise InputError(f"--format must be one of {', '.join(FORMATS)}, got {args.format!r}")
    checkpoint = pathlib.Path(args.checkpoint)
    if not (checkpoint / "config.json").is_file():
        raise InputError(
            f"--checkpoint {args.checkpoint!r} has no config.json: not a training workdir"
        )
    out = pathlib.Path(args.out)
    if out.is_dir():
        raise InputError(f"--out {args.out!r} is a folder; give the file to write")
    if out.parent.exists() and not out.parent.is_dir():
        raise InputError(f"--out {args.out!r}: {str(out.parent)!r} is a file, not a folder")
    meta = export(checkpoint, out, args.format)

    def spec(item):
        return f"{item['name']} {item['dtype']}[{', '.join(map(str, item['shape']))}]"

    print(f"{meta['format']} model of step {meta['step']} -> {out} ({out.stat().st_size:,} bytes)")
    inputs = ", ".join(spec(i) for i in meta["inputs"])
    print(f"inputs: {inputs}; output: {spec(meta['outputs'][0])} metres")
    print(f"sidecar: {sidecar_path(out)}")
    return 0


if __name__ == "__main__":
    cli.run(main)
