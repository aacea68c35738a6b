"""A trained run's inference function as a file: StableHLO (``jax.export``) or ONNX.

The exported function is the one inference path, ``DepthModel.predict`` on
``rgb_to_unit(image)`` (what `ed_jax.eval.inference.Predictor.image_depth` jits), with the
newest checkpoint's parameters baked in as constants:

    image           uint8   [B, H, W, 3]  RGB at the model's ``image_size`` (H, W)
    embodied_depth  float32 [B, H, W]     metres (0 = invalid), as `ed_jax.model_inputs` builds it
    text_feature    float32 [B, F]        only for models with text (``config.model.uses_text``)
    ->  depth       float32 [B, H, W]     metres

The batch dimension B is symbolic in both formats: one file serves any batch size.

Both exporters write a JSON sidecar ``FILE.json`` beside the model: the input names, shapes
(B as "batch") and dtypes, the model's ``image_size``, ``max_depth``, ``uses_text`` (whether
``text_feature`` is an input), the crop the run was trained with ("kb" for KITTI Eigen), the
checkpoint step, and the run's whole config, from which `ed_jax.predict.frame_inputs` and
`ed_jax.text.featurizer.make_featurizer` rebuild the inputs as in training.

ONNX goes through jax2onnx (an optional dependency imported only by `export_onnx`; see
`INSTALL_JAX2ONNX`), which
converts every primitive of this network, nothing rewritten: the depthwise 3×3 convolutions
(pad + shifted multiply-adds), LayerNorm, the transposed channel attention (einsum, L2 norm,
softmax), exact GELU (ONNX ``Gelu``, approximate="none"), pixel (un)shuffle
(reshape/transpose), the embodied-depth normalisation (isnan/isinf/log) and the sigmoid head.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import pathlib
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from ed_jax.atomic_file import atomic_file
from ed_jax.errors import InputError, read_json_file
from ed_jax.experiment.config import to_dict
from ed_jax.experiment.trained import load_trained
from ed_jax.models.depth_model import rgb_to_unit
from ed_jax.predict import crop_for
from ed_jax.train.train_state import merge_model

#: Names of the exported function's inputs, in order (``text_feature`` only with text).
INPUT_NAMES = ("image", "embodied_depth", "text_feature")
OUTPUT_NAME = "depth"
#: Name of the symbolic batch dimension (in the sidecar's shapes and the ONNX inputs).
BATCH = "batch"
#: Platforms a StableHLO export is lowered for (one module per platform in one file).
DEFAULT_PLATFORMS = ("cpu", "cuda")
#: The export formats.
FORMATS = ("stablehlo", "onnx")
#: jax2onnx 0.17.1 declares orbax-checkpoint<0.11.37 (and Equinox, dm-pix, netron,
#: orbax-export), none of which converting this network uses: a plain install would
#: downgrade the locked orbax-checkpoint 0.12, so it goes in without its dependency list.
INSTALL_JAX2ONNX = (
    "pip install onnx==1.23.2 onnx-ir==1.2.0 && pip install --no-deps jax2onnx==0.17.1"
)


def sidecar_path(path: str | os.PathLike) -> pathlib.Path:
    """The JSON sidecar of an exported model: ``FILE.json`` beside ``FILE``."""
    path = pathlib.Path(path)
    return path.with_name(path.name + ".json")


def read_sidecar(path: str | os.PathLike) -> dict:
    """The sidecar of the exported model ``path`` (`InputError` if missing or malformed)."""
    return read_json_file(sidecar_path(path), what="export sidecar")


def _inference(workdir):
    """(fn(*inputs) -> depth, input specs [(name, shape, dtype)], sidecar dict) of a run."""
    run, state, config = load_trained(workdir)
    m = config.model
    if m.text_encoder_trained:
        # The exported signature takes a float feature [B, F]; a trained text encoder reads
        # token ids, and its gather has not been checked through jax2onnx.
        raise InputError(
            f"run {str(workdir)!r} trains its text encoder (model.text_encoder="
            f"{m.text_encoder!r}): export supports model.text_encoder='frozen' only"
        )
    model = merge_model(run.graphdef, state.params, state.rest)
    h, w = m.image_size
    specs = [("image", (BATCH, h, w, 3), "uint8"), ("embodied_depth", (BATCH, h, w), "float32")]
    if m.uses_text:
        specs.append(("text_feature", (BATCH, m.text_feature_dim), "float32"))

        def fn(image, embodied_depth, text_feature):
            return model.predict(rgb_to_unit(image), embodied_depth, text_feature)
    else:

        def fn(image, embodied_depth):
            return model.predict(rgb_to_unit(image), embodied_depth, None)

    meta = {
        "inputs": [{"name": n, "shape": list(s), "dtype": d} for n, s, d in specs],
        "outputs": [{"name": OUTPUT_NAME, "shape": [BATCH, h, w], "dtype": "float32"}],
        "units": {"image": "uint8 RGB", "embodied_depth": "metres", "depth": "metres"},
        "image_size": [h, w],
        "max_depth": float(m.max_depth),
        "uses_text": bool(m.uses_text),
        "text_feature_dim": int(m.text_feature_dim) if m.uses_text else None,
        "crop": crop_for(config),
        "step": int(state.step),
        "checkpoint": str(pathlib.Path(workdir).resolve()),
        "jax_version": jax.__version__,
        "config": to_dict(config),
    }
    return fn, specs, meta


def _abstract_inputs(specs) -> list[jax.ShapeDtypeStruct]:
    """ShapeDtypeStructs of ``specs`` with one shared symbolic batch dimension."""
    (batch,) = jax.export.symbolic_shape(BATCH)
    return [
        jax.ShapeDtypeStruct(tuple(batch if d == BATCH else d for d in shape), jnp.dtype(dtype))
        for _, shape, dtype in specs
    ]


def _write(out: pathlib.Path, data: bytes, meta: dict) -> dict:
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(out) as f:
        f.write(data)
    with atomic_file(sidecar_path(out)) as f:
        f.write((json.dumps(meta, indent=2) + "\n").encode())
    return meta


def export_stablehlo(workdir, out, *, platforms=DEFAULT_PLATFORMS) -> dict:
    """Serialises the run's inference function (``jax.export``) to ``out``, sidecar to ``out.json``.

    Args:
      workdir: a training run directory (``config.json`` and ``checkpoints/``).
      out: the file to write (serialised `jax.export.Exported`, input shapes included).
      platforms: the platforms lowered for (``jax.export`` lowers for each of them on any
        machine; the exported call picks the one it runs on).

    Returns:
      The sidecar dict (``format``, ``platforms`` and what the module docstring lists).
    """
    fn, specs, meta = _inference(workdir)
    exported = jax.export.export(jax.jit(fn), platforms=tuple(platforms))(*_abstract_inputs(specs))
    meta = {"format": "stablehlo", "platforms": list(exported.platforms), **meta}
    return _write(pathlib.Path(out), bytes(exported.serialize()), meta)


def load_stablehlo(path):
    """The depth function of a `export_stablehlo` file.

    Args:
      path: the exported file.

    Returns:
      ``predict(image, embodied_depth[, text_feature]) -> float32 [B, H, W]`` metres (NumPy),
      with the inputs of the module docstring; ``predict.exported`` is the `jax.export.Exported`
      and ``predict.input_names`` its inputs' names.
    """
    path = pathlib.Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"exported model {str(path)!r} does not exist") from None
    except OSError as error:
        raise InputError(f"cannot read exported model {str(path)!r}: {error}") from None
    try:
        exported = jax.export.deserialize(bytearray(data))
    except Exception as error:  # flatbuffers raises assorted errors on foreign bytes
        raise InputError(
            f"{str(path)!r} is not a serialised jax.export model (export_stablehlo): "
            f"{type(error).__name__}: {error}"
        ) from None
    names = INPUT_NAMES[: len(exported.in_avals)]
    call = jax.jit(exported.call)

    def predict(*inputs):
        if len(inputs) != len(names):
            raise InputError(f"{str(path)!r} takes {len(names)} inputs {names}, got {len(inputs)}")
        arrays = []
        for name, value, aval in zip(names, inputs, exported.in_avals, strict=True):
            value = np.asarray(value)
            if value.dtype != aval.dtype or value.ndim != len(aval.shape):
                raise InputError(
                    f"{name} must be {aval.dtype} {aval.str_short()}, got {value.dtype} "
                    f"{value.shape}"
                )
            arrays.append(value)
        return np.asarray(call(*arrays))

    predict.exported = exported
    predict.input_names = names
    return predict


@contextlib.contextmanager
def _quiet_converter():
    # jax2onnx imports its Equinox/dm-pix plugins eagerly and logs one warning per module it
    # skips (neither is needed for Flax NNX); onnx_ir warns for every shape constant it
    # stores without a value type; its Flax plugins still read the deprecated
    # ``Variable.value``. All noise here; errors still show.
    loggers = [logging.getLogger(n) for n in ("jax2onnx", "onnx_ir")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=DeprecationWarning, module="jax2onnx")
            yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def export_onnx(workdir, out, *, opset: int = 23) -> dict:
    """Converts the run's inference function to ONNX with jax2onnx; sidecar to ``out.json``.

    Args:
      workdir: a training run directory.
      out: the ``.onnx`` file to write (one self-contained file; ONNX protobufs stop at 2 GiB,
        far above the ``paper`` model's ~0.4 GB).
      opset: the ONNX opset (jax2onnx's default, 23; onnxruntime >= 1.22 runs it).

    Returns:
      The sidecar dict (``format``, ``converter``, ``opset`` and the module docstring's keys).
    """
    try:
        with _quiet_converter():
            import jax2onnx
    except ImportError as error:
        raise InputError(
            f"--format onnx needs the jax2onnx converter ({error}): {INSTALL_JAX2ONNX}"
        ) from None
    from importlib.metadata import version

    fn, specs, meta = _inference(workdir)
    with _quiet_converter():
        proto = jax2onnx.to_onnx(
            fn,
            _abstract_inputs(specs),
            model_name="ed_jax_depth",
            opset=opset,
            input_names=[name for name, _, _ in specs],
            output_names=[OUTPUT_NAME],
            return_mode="proto",
        )
    meta = {
        "format": "onnx",
        "converter": f"jax2onnx {version('jax2onnx')}",
        "opset": opset,
        **meta,
    }
    return _write(pathlib.Path(out), proto.SerializeToString(), meta)


def export(workdir, out, fmt: str) -> dict:
    """`export_stablehlo` or `export_onnx` by ``fmt`` (one of `FORMATS`)."""
    if fmt not in FORMATS:
        raise InputError(f"format must be one of {FORMATS}, got {fmt!r}")
    return (export_stablehlo if fmt == "stablehlo" else export_onnx)(workdir, out)
