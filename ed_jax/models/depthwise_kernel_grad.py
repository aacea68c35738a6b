"""The kernel gradient of the 3x3 depthwise convolution as a native CPU kernel inside XLA.

For a depthwise convolution y = x ⋆ k with zero 'SAME' padding, the kernel gradient is

    dk[i, j, c] = Σ_{b, y, x} x[b, y + i - 1, x + j - 1, c] · g[b, y, x, c]        (g = dL/dy)

XLA's CPU backend computes it by materialising nine shifted copies of x in the forward pass
(kept as residuals for the backward pass) and reducing each product with YNNPACK: 18 % + 6 % of
the ``small`` image step (profile in docs/results.md, "Train steps against the PyTorch peer").
:func:`depthwise_kernel_grad` reads x and g once instead, accumulating each image row in float32
and the rows in float64, inside the compiled step.

How: a typed XLA FFI custom call (``jax.ffi``) whose handler is a numba ``cfunc``, so it needs no
C compiler and no extension module. The handler reads the FFI call frame (the C structs of
``xla/ffi/api/c_api.h``, stable ABI) by offset: 8-byte words on the 64-bit platforms jaxlib ships
for.

When: only on the CPU backend, with one device (a custom call has no sharding rule, so a sharded
step would gather its operands), float32 operands, and unless ``ED_JAX_NATIVE_KERNELS=0``. The
convolution falls back to XLA's own computation everywhere else, with the same numbers
(tests/test_models_convolutions.py checks both paths against ``lax.conv_general_dilated``).
"""

from __future__ import annotations

import ctypes
import functools
import os

import jax
import jax.numpy as jnp
import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

#: Name of the custom-call target in the compiled HLO.
TARGET = "ed_jax_depthwise3x3_kernel_grad"
#: Environment variable that turns the native kernel off ("0"): XLA's computation instead.
ENV_SWITCH = "ED_JAX_NATIVE_KERNELS"

# XLA FFI C API (xla/ffi/api/c_api.h) constants and byte offsets the handler reads.
_EXTENSION_METADATA = 1  # XLA_FFI_Extension_Metadata
_STAGE_EXECUTE = 3  # XLA_FFI_ExecutionStage_EXECUTE
_FRAME_WORDS = 15  # XLA_FFI_CallFrame up to rets.rets (attrs and the future pointer follow)
_FRAME_EXTENSION, _FRAME_API, _FRAME_STAGE = 1, 2, 4  # word indices in XLA_FFI_CallFrame
_FRAME_ARGS, _FRAME_RETS = 9, 14  # args.args and rets.rets (void**)
_API_VERSION_OFFSET = 32  # XLA_FFI_Api.api_version.major_version (then minor_version)
_METADATA_VERSION_OFFSET = 24  # XLA_FFI_Metadata.api_version.major_version (then minor)
_METADATA_TRAITS_OFFSET = 32  # XLA_FFI_Metadata.traits (uint32)
_BUFFER_DATA, _BUFFER_DIMS = 3, 5  # word indices in XLA_FFI_Buffer


@intrinsic
def _pointer(typingctx, address):
    """int64 address → void* (numba has no cast for it)."""

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)

    return types.voidptr(types.int64), codegen


@numba.njit(cache=True, inline="always")
def _words(address, n):
    return numba.carray(_pointer(address), (n,), np.int64)


@numba.njit(cache=True, nogil=True)
def kernel_grad(x: np.ndarray, g: np.ndarray, out: np.ndarray) -> None:
    """dk of a 3x3 depthwise 'SAME' cross-correlation, written into ``out``.

    Args:
        x: [B, H, W, C] float32, the convolution's input.
        g: [B, H, W, C] float32, the gradient of the loss with respect to its output.
        out: [3, 3, C] float32; tap (i, j) pairs the input pixel at offset (i - 1, j - 1).
    """
    b, h, w, c = x.shape
    total = np.zeros((3, 3, c), np.float64)
    row = np.zeros((3, 3, c), np.float32)
    for flat_row in range(b * h):  # one output row at a time: x and g are read once
        n, y = flat_row // h, flat_row % h
        row[:] = 0.0
        for i in range(3):
            source_y = y + i - 1
            if source_y < 0 or source_y >= h:
                continue
            for x_out in range(w):
                for j in range(3):
                    source_x = x_out + j - 1
                    if source_x < 0 or source_x >= w:
                        continue
                    for ch in range(c):  # innermost and contiguous: vectorised
                        row[i, j, ch] += x[n, source_y, source_x, ch] * g[n, y, x_out, ch]
        total += row
    out[:] = total


def _handler(call_frame):
    """XLA FFI handler, compiled to a C function by :func:`_registered`:
    XLA_FFI_Error* (XLA_FFI_CallFrame*); NULL means success."""
    frame = numba.carray(call_frame, (_FRAME_WORDS,), np.int64)
    extension = frame[_FRAME_EXTENSION]
    if extension != 0:
        # XLA asks for the handler's metadata once, at registration: answer with the API
        # version of the framework that asks, and no traits.
        base = _words(extension, 4)  # XLA_FFI_Extension_Base, then the metadata pointer
        if base[1] & 0xFFFFFFFF == _EXTENSION_METADATA:
            metadata = base[3]
            api = frame[_FRAME_API]
            ours = numba.carray(_pointer(metadata + _METADATA_VERSION_OFFSET), (2,), np.int32)
            theirs = numba.carray(_pointer(api + _API_VERSION_OFFSET), (2,), np.int32)
            ours[0] = theirs[0]
            ours[1] = theirs[1]
            numba.carray(_pointer(metadata + _METADATA_TRAITS_OFFSET), (1,), np.uint32)[0] = 0
        return _pointer(0)
    if frame[_FRAME_STAGE] & 0xFFFFFFFF != _STAGE_EXECUTE:
        return _pointer(0)
    args, rets = _words(frame[_FRAME_ARGS], 2), _words(frame[_FRAME_RETS], 1)
    x_buffer, g_buffer, out_buffer = _words(args[0], 6), _words(args[1], 6), _words(rets[0], 6)
    dims = _words(x_buffer[_BUFFER_DIMS], 4)
    shape = (dims[0], dims[1], dims[2], dims[3])
    x = numba.carray(_pointer(x_buffer[_BUFFER_DATA]), shape, np.float32)
    g = numba.carray(_pointer(g_buffer[_BUFFER_DATA]), shape, np.float32)
    out = numba.carray(_pointer(out_buffer[_BUFFER_DATA]), (3, 3, dims[3]), np.float32)
    kernel_grad(x, g, out)
    return _pointer(0)


@functools.cache
def _registered() -> bool:
    """Compile :func:`_handler` (numba's disk cache makes that a load after the first time) and
    register it as the FFI target, once per process, on first use rather than at import (a
    cold compile takes seconds); False where this jaxlib refuses it."""
    handler = numba.cfunc(types.voidptr(types.voidptr), cache=True)(_handler)
    new_capsule = ctypes.pythonapi.PyCapsule_New
    new_capsule.restype = ctypes.py_object
    new_capsule.argtypes = (ctypes.c_void_p, ctypes.c_char_p, ctypes.c_void_p)
    capsule = new_capsule(handler.address, b"xla._CUSTOM_CALL_TARGET", None)
    try:
        jax.ffi.register_ffi_target(TARGET, capsule, platform="cpu")
    except Exception:  # an incompatible jaxlib: XLA's own computation is always correct
        return False
    return True


def usable(x: jax.Array) -> bool:
    """Whether :func:`depthwise_kernel_grad` applies to input x [B, H, W, C] in this process."""
    return (
        os.environ.get(ENV_SWITCH, "1") != "0"
        and x.ndim == 4
        and x.dtype == jnp.float32
        and jax.default_backend() == "cpu"
        and jax.device_count() == 1
        and _registered()
    )


def depthwise_kernel_grad(x: jax.Array, g: jax.Array) -> jax.Array:
    """dk [3, 3, C] of the 3x3 depthwise 'SAME' convolution of x [B, H, W, C] given the output
    gradient g [B, H, W, C] (both float32), computed by :func:`kernel_grad` inside XLA.
    Call it only where :func:`usable` holds."""
    if x.shape != g.shape:
        raise ValueError(f"x shape {x.shape} and g shape {g.shape} must be equal")
    if x.ndim != 4 or x.dtype != jnp.float32 or g.dtype != jnp.float32:
        raise ValueError(f"x and g must be float32 [B, H, W, C], got {x.dtype} {x.shape}")
    if not _registered():
        raise RuntimeError(f"this jaxlib refused the FFI target {TARGET}; see usable()")
    result = jax.ShapeDtypeStruct((3, 3, x.shape[-1]), jnp.float32)
    return jax.ffi.ffi_call(TARGET, result, vmap_method="sequential")(x, g)
