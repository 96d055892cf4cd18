"""Shared plumbing for the thin CLIs: logging and one-line error reporting."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Callable

REPO_ROOT = Path(__file__).resolve().parents[1]


def main_guard(main: Callable[[], int | None]) -> None:
    """Run a tool's main(); library errors become one clear line on stderr and exit code 1."""
    from odom.errors import LIBRARY_ERRORS

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        code = main()
    except LIBRARY_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("interrupted: outputs written so far are kept", file=sys.stderr)
        sys.exit(130)
    sys.exit(code or 0)
