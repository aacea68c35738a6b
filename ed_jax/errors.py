"""The project's error type for bad input: a user's file, flag, setting or array.

Raised where an input is checked, with a message that names the offending argument, key,
file or frame and the value received:

    raise InputError(f"camera height must be > 0, got {height!r}")

The command-line entry points (`ed_jax.cli.run`) turn an `InputError` into one line
on stderr and exit status 2. Every other exception, a `ValueError` from deep inside JAX or
NumPy included, is a bug in this project or a library and keeps its traceback.

`InputError` subclasses `ValueError`, so code that catches `ValueError` (and the
convention in DESIGN.md: "raise ValueError naming the argument") keeps working.
"""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any


class InputError(ValueError):
    """A bad input: the message names what was wrong and the value received."""


def read_json_file(path: str | os.PathLike, *, what: str = "JSON file") -> Any:
    """Parses a JSON file; a missing, unreadable or malformed file raises `InputError`.

    Args:
        path: the file.
        what: what the file is, for the message (e.g. "run config").

    Returns:
        The parsed JSON value.
    """
    path = pathlib.Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{what} {str(path)!r} does not exist") from None
    except IsADirectoryError:
        raise InputError(f"{what} {str(path)!r} is a directory, not a file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"cannot read {what} {str(path)!r}: {error}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        state = "is empty" if not text.strip() else f"is not valid JSON ({error})"
        raise InputError(f"{what} {str(path)!r} {state}; truncated or not JSON?") from None


def output_directory(path: str | os.PathLike, *, what: str = "output folder") -> pathlib.Path:
    """Creates the folder ``path`` (and its parents) if needed; `InputError` if it cannot be.

    Args:
        path: the folder (a run's ``--workdir``, say).
        what: what the folder is, for the message (e.g. "--workdir").

    Returns:
        ``path`` as a `pathlib.Path`.
    """
    path = pathlib.Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{what} {str(path)!r} is an existing file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise InputError(
            f"{what} {str(path)!r}: a part of the path is a file, not a folder"
        ) from None
    except PermissionError:
        raise InputError(f"{what} {str(path)!r} cannot be created: permission denied") from None
    return path
