"""Entry-point wrapper shared by the experiment scripts.

A user's mistake (a bad flag value, a missing file, a malformed calibration) should
end in one line that names the argument and the value, and a non-zero exit, not a
traceback. `ED_JAX_TRACEBACK=1` re-raises for debugging.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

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


def run(main: Callable, argv=None) -> None:
    """Calls `main(argv)` and exits: its int result (0 otherwise), or 2 on a user error."""
    die_with_parent()
    try:
        result = main(argv)
    except (ValueError, FileNotFoundError, NotADirectoryError) as error:
        if os.environ.get("ED_JAX_TRACEBACK"):
            raise
        program = os.path.basename(sys.argv[0]) or "ed_jax"
        print(f"{program}: error: {error}", file=sys.stderr)
        sys.exit(2)
    sys.exit(result if isinstance(result, int) else 0)
