"""Entry-point wrapper shared by the experiment scripts.

A user's mistake (a bad flag value, a missing file, a malformed calibration) should
end in one line that names the argument and the value, and a non-zero exit, not a
traceback. `ED_JAX_TRACEBACK=1` re-raises for debugging.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable


def run(main: Callable, argv=None) -> None:
    """Calls `main(argv)` and exits: its int result (0 otherwise), or 2 on a user error."""
    try:
        result = main(argv)
    except (ValueError, FileNotFoundError, NotADirectoryError) as error:
        if os.environ.get("ED_JAX_TRACEBACK"):
            raise
        program = os.path.basename(sys.argv[0]) or "ed_jax"
        print(f"{program}: error: {error}", file=sys.stderr)
        sys.exit(2)
    sys.exit(result if isinstance(result, int) else 0)
