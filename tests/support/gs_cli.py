"""Running `groundstation` as a person would (`run`: a new interpreter, for the end-to-end tests) or its command line
in this process (`run_here`: the unit tests, without the second or two a new interpreter spends importing), and a
free UDP port on 127.0.0.1 for it (the NatNet CLI tests)."""

from __future__ import annotations

import contextlib
import io
import socket
import subprocess
import sys

from groundstation.cli import main


def run(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    """`python -m groundstation ARGS`, its output captured as text."""
    return subprocess.run([sys.executable, "-m", "groundstation", *args], capture_output=True, text=True, timeout=timeout)


def run_here(*args: str) -> subprocess.CompletedProcess:
    """`groundstation ARGS` through the command line's `main` in this process: its exit code and what it printed, in
    the fields `run` fills (an argparse exit is the code it exits with)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return subprocess.CompletedProcess(["groundstation", *args], code, out.getvalue(), err.getvalue())


def free_port() -> int:
    """A UDP port on 127.0.0.1 that nothing holds now (bound, read, released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
