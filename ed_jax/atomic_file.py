"""Files written whole or not at all: caches and results that a killed run must not truncate.

    with atomic_file(path) as f:       # a binary file object
        np.savez(f, features=features)

The bytes go to a fresh temporary file beside ``path`` (``tempfile.mkstemp``: a unique name
even for two threads, or two hosts with the same process id on a shared file system) and
replace ``path`` in one ``os.replace`` when the block ends without an error. On an error, or a
kill, ``path`` keeps its previous content (or stays absent); the temporary is removed on an
error (a kill can leave one ``.<name>.*.tmp`` file behind, which no reader looks at).
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile
from collections.abc import Iterator
from typing import BinaryIO


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike) -> Iterator[BinaryIO]:
    """A binary file object whose bytes replace ``path`` when the ``with`` block succeeds."""
    path = pathlib.Path(path)
    descriptor, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(descriptor, "wb") as file:
            yield file
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
