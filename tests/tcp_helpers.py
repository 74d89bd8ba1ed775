"""Helpers for the berthil-tcp tests: free loopback ports and subprocesses read line by line."""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence

from berthil.paths import REPO_ROOT


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the kernel's choice)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Proc:
    """A subprocess whose combined output is read line by line with deadlines; always ended by
    :meth:`close` (SIGINT, then kill)."""

    def __init__(self, argv: Sequence[str]) -> None:
        self.argv = list(argv)
        self.proc = subprocess.Popen(
            self.argv,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            cwd=REPO_ROOT,
        )
        self.lines: list[str] = []
        self._partial = b""

    @classmethod
    def berthil(cls, *args: str) -> Proc:
        return cls([sys.executable, "-m", "berthil", *args])

    def _read_some(self, timeout_s: float) -> bool:
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        if not select.select([fd], [], [], max(timeout_s, 0.0))[0]:
            return True
        chunk = os.read(fd, 65536)
        if not chunk:
            return False
        *done, self._partial = (self._partial + chunk).split(b"\n")
        self.lines += [line.decode("utf-8", "replace") for line in done]
        return True

    def wait_for(self, text: str, timeout_s: float = 10.0) -> str:
        """The first output line containing ``text``; AssertionError with the output if none."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            for line in self.lines[seen:]:
                if text in line:
                    return line
            seen = len(self.lines)
            left = deadline - time.monotonic()
            if left <= 0 or not self._read_some(min(left, 0.1)):
                raise AssertionError(f"{self.argv[:4]}: no line with {text!r}:\n" + self.output())
            if self.proc.poll() is not None and not self._read_some(0.0):
                raise AssertionError(
                    f"{self.argv[:4]} exited: {text!r} not seen:\n" + self.output()
                )

    def output(self) -> str:
        return "\n".join(self.lines + ([self._partial.decode()] if self._partial else []))

    def interrupt(self, timeout_s: float = 10.0) -> int:
        """Ctrl-C, wait for the exit, read the rest of the output; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        code = self.proc.wait(timeout_s)
        assert self.proc.stdout is not None
        rest = b""
        while chunk := os.read(self.proc.stdout.fileno(), 65536):  # exited: read up to EOF
            rest += chunk
        *done, self._partial = (self._partial + rest).split(b"\n")
        self.lines += [line.decode("utf-8", "replace") for line in done]
        return code

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
