"""Shared timing helpers for the benchmark scripts (they print JSON, never assert)."""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable

import jax

from ed_jax.errors import InputError


def median_ms(fn: Callable[[], object], *, runs: int = 20, warmup: int = 3) -> float:
    """Median wall time of `fn()` in milliseconds, blocking on JAX results."""
    for _ in range(warmup):
        jax.block_until_ready(fn())
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def machine() -> dict:
    """What the numbers were measured on."""
    return {
        "cores": os.cpu_count(),
        "jax_backend": jax.default_backend(),
        "jax_version": jax.__version__,
    }


# ---------------------------------------------------------------- profiler op categories


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        byte = buf[i]
        i += 1
        result |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return result, i


def _proto_fields(buf: bytes):
    """(field number, value) pairs of one protobuf message (varint, fixed and bytes fields)."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = int.from_bytes(buf[i : i + 8], "little"), i + 8
        elif wire == 5:
            value, i = int.from_bytes(buf[i : i + 4], "little"), i + 4
        elif wire == 2:
            length, i = _varint(buf, i)
            value, i = buf[i : i + length], i + length
        else:
            raise InputError(f"unsupported protobuf wire type {wire}")
        yield field, value


def xplane_event_durations(path: str) -> dict[str, float]:
    """Total duration (ms) per event name over the host planes of a ``.xplane.pb`` trace.

    A minimal reader of the XSpace proto (XSpace.planes=1; XPlane.lines=3, event_metadata=4;
    XLine.events=4; XEvent.metadata_id=1, duration_ps=3; XEventMetadata.name=2), so the bench
    needs no TensorBoard/xprof install. On the CPU backend each executed XLA thunk (one fusion,
    dot or convolution) is one event named after its HLO instruction.
    """
    totals: dict[str, float] = {}
    with open(path, "rb") as f:
        data = f.read()
    for field, plane in _proto_fields(data):
        if field != 1:
            continue
        names, lines = {}, []
        for pf, pv in _proto_fields(plane):
            if pf == 4:
                entry = dict(_proto_fields(pv))
                meta = dict(_proto_fields(entry.get(2, b"")))
                names[entry.get(1, 0)] = meta.get(2, b"").decode(errors="replace")
            elif pf == 3:
                lines.append(pv)
        for line in lines:
            for lf, lv in _proto_fields(line):
                if lf == 4:
                    event = dict(_proto_fields(lv))
                    name = names.get(event.get(1, 0), "")
                    totals[name] = totals.get(name, 0.0) + event.get(3, 0) / 1e9
    return totals
