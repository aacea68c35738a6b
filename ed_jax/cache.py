"""Where ed_jax keeps what it computes once: rendered data, text features, compiled programs."""

from __future__ import annotations

import hashlib
import json
import os
import pathlib


def default_cache_dir() -> pathlib.Path:
    """``~/.cache/ed_jax`` (or ``$ED_JAX_CACHE``)."""
    return pathlib.Path(os.environ.get("ED_JAX_CACHE", pathlib.Path.home() / ".cache" / "ed_jax"))


def cache_key(payload: dict) -> str:
    """16 hex digits naming a cache file: sha256 of ``payload`` as sorted JSON."""
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]
