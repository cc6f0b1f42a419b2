"""Shared command-line plumbing: one-line errors instead of tracebacks.

Every ``tools/*.py`` wraps its ``main`` with :func:`run`. Errors a user can fix (bad config, missing
file, unreadable weights or image) print ``error: <message>`` on stderr and exit with status 2.
Set ``FRUITNET_DEBUG=1`` to see the full traceback instead.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence

USER_ERRORS: tuple[type[BaseException], ...] = (ValueError, FileNotFoundError, OSError, KeyError)


def run(
    main: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None
) -> int:
    """Call ``main(argv)`` and turn user errors into a one-line message and exit status 2."""
    try:
        return int(main(argv) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except USER_ERRORS as err:
        if os.environ.get("FRUITNET_DEBUG"):
            raise
        message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"error: {message}", file=sys.stderr)
        return 2
