"""The shared child-process output collector (demo, benchmarks, tests)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dynadepth_ros.proc_output import OutputCollector

SCRIPT = (
    "import signal, sys, time\n"
    "signal.signal(signal.SIGINT, lambda *a: sys.exit(3))\n"
    "print('ready', flush=True)\n"
    "time.sleep(60)\n"
)


def test_collects_logs_waits_and_stops_with_sigint(tmp_path: Path) -> None:
    log = tmp_path / "child.log"
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = OutputCollector(proc, log=log)
    assert out.wait_for("ready", timeout=30)
    assert not out.wait_for("never printed", timeout=0.3)
    assert out.stop(timeout=30) == 3  # SIGINT reached the child's handler
    assert log.read_text() == "ready\n" and out.text() == "ready\n"


def test_wait_for_returns_false_when_the_child_exits_first() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "print('bye')"], stdout=subprocess.PIPE, text=True)
    out = OutputCollector(proc)
    assert not out.wait_for("ready", timeout=30)
    assert out.finish() == 0 and out.lines == ["bye\n"]


def test_refuses_a_process_without_a_stdout_pipe() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        with pytest.raises(ValueError, match=r"stdout=subprocess\.PIPE"):
            OutputCollector(proc)
    finally:
        proc.wait()
