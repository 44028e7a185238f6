"""A spawned child's stdout and stderr into a file (appended), so that nothing it prints can block its parent's
loop: the flight's children (flight/children.py) and the emulated Wi-Fi's process (emulator/link_proc.py)."""

from __future__ import annotations

import os
import sys


def redirect_output(path: str | None) -> None:
    """Point file descriptors 1 and 2, and sys.stdout/stderr (line-buffered), at `path`; None leaves them."""
    if path is None:
        return
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
    sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
