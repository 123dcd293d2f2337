"""Helpers for tests that run executables: collect output in a thread, wait for a line."""

from __future__ import annotations

import subprocess
import threading
import time


class OutputCollector:
    """Reads a text-mode ``Popen``'s stdout line by line in a daemon thread."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        self.proc = proc
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    def text(self) -> str:
        """Everything read so far."""
        return "".join(self.lines)

    def wait_for(self, needle: str, timeout: float) -> bool:
        """True once ``needle`` appeared in the output; False on timeout or process exit."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if needle in self.text():
                return True
            if self.proc.poll() is not None:
                self._thread.join(timeout=5)
                return needle in self.text()
            time.sleep(0.1)
        return False

    def finish(self, timeout: float = 60) -> int:
        """Wait for exit (kill after ``timeout``), return the exit status."""
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._thread.join(timeout=5)
        return self.proc.returncode
