"""Collect a child process's output in a thread and wait for a line (the demo, benchmarks and tests).

No ROS imports: it only wraps ``subprocess.Popen``.
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from pathlib import Path


class OutputCollector:
    """Reads a text-mode ``Popen``'s stdout line by line in a daemon thread.

    log: also write every line to this file; echo_prefix: also print every line with this prefix.
    """

    def __init__(self, proc: subprocess.Popen[str], log: Path | None = None, echo_prefix: str | None = None) -> None:
        if proc.stdout is None:
            raise ValueError("OutputCollector needs a Popen with stdout=subprocess.PIPE and text=True")
        self.proc = proc
        self.lines: list[str] = []
        self._log = log
        self._echo_prefix = echo_prefix
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        fh = self._log.open("w") if self._log is not None else None
        try:
            for line in self.proc.stdout:
                self.lines.append(line)
                if fh is not None:
                    fh.write(line)
                if self._echo_prefix is not None:
                    print(f"{self._echo_prefix}{line}", end="", flush=True)
        finally:
            if fh is not None:
                fh.close()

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
        return int(self.proc.returncode)

    def stop(self, timeout: float = 30.0) -> int:
        """SIGINT (a ROS node's clean shutdown), then :meth:`finish`."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        return self.finish(timeout)
