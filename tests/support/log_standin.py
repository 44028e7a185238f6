"""A stand-in ground station: a child process running a test's script that logs through the real FlightLog and
prints "writer <pid>" first, then "k <tick>" as it goes (tests/e2e/test_flightlog_crashes.py and
test_shared_writer_crashes.py start, read and kill it)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def start_standin(script: str, *args: str) -> tuple[subprocess.Popen, int]:
    """The stand-in running `script` with `args`, and its log writer's pid (its first line)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-c", script, *args], stdout=subprocess.PIPE, text=True, cwd=REPO,
                            env=env)
    assert proc.stdout is not None
    first = proc.stdout.readline().split()
    assert first[:1] == ["writer"], first
    return proc, int(first[1])


@contextmanager
def killed_after(script: str, *args: str) -> Iterator[tuple[subprocess.Popen, int]]:
    """`start_standin`, SIGKILLed when the block ends."""
    proc, writer_pid = start_standin(script, *args)
    try:
        yield proc, writer_pid
    finally:
        proc.kill()
        proc.wait()


def read_progress(proc: subprocess.Popen, at_least: int) -> int:
    """Read the stand-in's lines until it reports tick `at_least` or later; that tick."""
    assert proc.stdout is not None
    while True:
        words = proc.stdout.readline().split()
        assert words, "the ground station ended early"
        if words[0] == "k" and int(words[1]) >= at_least:
            return int(words[1])
