"""Entry-point wrapper shared by the experiment scripts.

A user's mistake (a bad flag value, a missing file, a malformed calibration) ends in one
line that names the argument, file or key and the value, and exit status 2, not a
traceback. Only `ed_jax.errors.InputError` (raised where an input is checked) and the
operating system's errors about a named path count as the user's: any other exception,
a `ValueError` from inside JAX or NumPy included, is a bug and keeps its traceback.
`ED_JAX_TRACEBACK=1` re-raises user errors too, for debugging.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from ed_jax.errors import InputError

#: Set by a parent that starts this script as a worker (the parallel demo): its process id.
PARENT_PID_ENV = "ED_JAX_PARENT_PID"


def die_with_parent() -> None:
    """With ``$ED_JAX_PARENT_PID`` set: get SIGKILL when that parent dies (Linux).

    Set in the child after exec, not in a ``preexec_fn`` (forking a multithreaded JAX
    process and running Python before exec can deadlock). A parent that died before the
    call leaves this process re-parented, which the pid check catches.
    """
    parent = os.environ.get(PARENT_PID_ENV)
    if not parent:
        return
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return  # not Linux: the parent stops its workers itself on a normal exit
    if os.getppid() != int(parent):
        sys.exit(1)


#: The operating system's errors that concern a path the user named (they carry its name).
_PATH_ERRORS = (
    FileNotFoundError,
    FileExistsError,
    NotADirectoryError,
    IsADirectoryError,
    PermissionError,
)


def is_user_error(error: BaseException) -> bool:
    """Whether ``error`` is a bad input (one line, exit 2) rather than a bug (traceback)."""
    if isinstance(error, InputError):
        return True
    return isinstance(error, _PATH_ERRORS) and error.filename is not None


def run(main: Callable, argv=None) -> None:
    """Calls `main(argv)` and exits: its int result (0 otherwise), or 2 on a user error."""
    die_with_parent()
    try:
        result = main(argv)
    except Exception as error:
        if not is_user_error(error) or os.environ.get("ED_JAX_TRACEBACK"):
            raise
        program = os.path.basename(sys.argv[0]) or "ed_jax"
        print(f"{program}: error: {error}", file=sys.stderr)
        sys.exit(2)
    sys.exit(result if isinstance(result, int) else 0)


def positive_int(text: str) -> int:
    """An argparse ``type`` for counts: an integer >= 1 (argparse names the flag)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value
