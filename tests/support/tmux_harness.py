"""A real terminal for end-to-end tests of terminal programs: a private tmux server, keys in, screen text out.

    with TmuxPane(dashboard_command(["tcp/127.0.0.1:7448"]), tmp_path) as pane:
        pane.wait_for(r"telemetry \\d+ Hz")
        pane.send_keys(" ")
        ...
        assert pane.exit_status(timeout_s=10) == 0

The command is any shell command line; `TmuxPane` wraps it so that, after it ends, its exit status and the
terminal settings before and after it (`stty -g`, `stty -a`) are written to files the test reads. Each pane has its own tmux
server (`tmux -L <unique socket>`), no status bar (so the pane really is width x height), and is killed on exit.
Nothing here knows about the dashboard except `dashboard_command`: point the same pane at `groundstation fly`
(which opens the dashboard itself) against the emulator by passing that command line instead.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def dashboard_command(endpoints: Sequence[str], blimp_id: str = "01", extra: Sequence[str] = (),
                      python: str = sys.executable) -> str:
    """The shell command line of `groundstation dashboard` connecting to `endpoints` (a fresh interpreter)."""
    argv = [python, "-m", "groundstation", "dashboard", "--blimp", blimp_id]
    for endpoint in endpoints:
        argv += ["--connect", endpoint]
    return shlex.join([*argv, *extra])


class TmuxPane:
    """One tmux pane running `command` in a width x height terminal, with helpers to read and type into it."""

    def __init__(self, command: str, workdir: Path, width: int = 80, height: int = 24,
                 env: dict[str, str] | None = None) -> None:
        self.command = command
        self.width, self.height = width, height
        self.socket = f"gs-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.workdir = Path(workdir)
        self.status_file = self.workdir / f"{self.socket}.status"
        self.stty_file = self.workdir / f"{self.socket}.stty"
        self.stty_before_file = self.workdir / f"{self.socket}.stty-before"
        self.stty_after_file = self.workdir / f"{self.socket}.stty-after"
        self.env = env or {}
        self.last_screen = ""

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> TmuxPane:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()

    def start(self) -> None:
        """Start the private server with the command in its only pane."""
        conf = self.workdir / f"{self.socket}.conf"
        conf.write_text("set -g status off\nset -g remain-on-exit on\nset -g history-limit 0\n")
        # `stty sane` first: the pane starts from known settings whatever touched the pty before. On the shared
        # VM, fresh panes were seen turning raw a few hundred ms after they started, with nothing of ours
        # involved (cause not found; other suites open and configure ptys concurrently).
        before, after = (shlex.quote(str(f)) for f in (self.stty_before_file, self.stty_after_file))
        wrapped = (f"stty sane; stty -g > {before}; {self.command}; echo $? > {shlex.quote(str(self.status_file))}; "
                   f"stty -g > {after}; stty -a > {shlex.quote(str(self.stty_file))} 2>&1; exec sleep 3600")
        env_args = [a for k, v in self.env.items() for a in ("-e", f"{k}={v}")]
        self._tmux("-f", str(conf), "new-session", "-d", "-s", "main", "-x", str(self.width), "-y", str(self.height),
                   "-c", str(REPO), *env_args, "sh", "-c", wrapped)

    def kill(self) -> None:
        """Kill the tmux server and everything in it (safe to call twice)."""
        subprocess.run(["tmux", "-L", self.socket, "kill-server"], capture_output=True, timeout=10)

    # ------------------------------------------------------------------ the screen
    def capture(self) -> str:
        """The visible text of the pane (no colours), one line per row."""
        self.last_screen = self._tmux("capture-pane", "-p", "-t", "main").stdout
        return self.last_screen

    def wait_for(self, condition: str | Callable[[str], object], timeout_s: float = 20.0, interval_s: float = 0.1):
        """Poll the screen until `condition` (a regex, or a function of the screen) holds; return its result.

        Fails with the last screen in the message, so a failing test shows what the terminal displayed.
        """
        check = (lambda screen: re.search(condition, screen)) if isinstance(condition, str) else condition
        deadline = time.monotonic() + timeout_s
        while True:
            screen = self.capture()
            result = check(screen)
            if result:
                return result
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {condition!r}; screen:\n{screen}")
            time.sleep(interval_s)

    # ------------------------------------------------------------------ input
    def send_keys(self, text: str) -> None:
        """Type `text` literally (a space is the space bar)."""
        self._tmux("send-keys", "-t", "main", "-l", text)

    # ------------------------------------------------------------------ the command
    def command_pid(self) -> int:
        """Pid of the wrapped command (the child of the pane's shell)."""
        shell = int(self._tmux("display-message", "-p", "-t", "main", "#{pane_pid}").stdout.strip())
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            children = Path(f"/proc/{shell}/task/{shell}/children").read_text().split()
            if children:
                return int(children[0])
            time.sleep(0.05)
        raise AssertionError("the pane's shell has no child process")

    def exit_status(self, timeout_s: float = 15.0) -> int | None:
        """The command's exit status once it ended, or None if it is still running after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.status_file.exists() and self.status_file.read_text().strip():
                return int(self.status_file.read_text().strip())
            time.sleep(0.05)
        return None

    def stty_after_exit(self, timeout_s: float = 5.0) -> str:
        """`stty -a` of the terminal as the command left it."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.stty_file.exists() and "speed" in self.stty_file.read_text():
                return self.stty_file.read_text()
            time.sleep(0.05)
        raise AssertionError("no stty output after the command ended")

    def terminal_restored(self, timeout_s: float = 5.0) -> bool:
        """True when the command left the terminal settings exactly as they were when it started."""
        self.stty_after_exit(timeout_s)
        return self.stty_before_file.read_text() == self.stty_after_file.read_text()

    def _tmux(self, *args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["tmux", "-L", self.socket, *args], capture_output=True, text=True, timeout=10,
                              check=True)


def terminal_is_cooked(stty: str) -> bool:
    """True when `stty -a` output shows canonical mode and echo on (what a shell expects)."""
    flags = set(stty.split())
    return "icanon" in flags and "echo" in flags
