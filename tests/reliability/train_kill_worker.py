"""Run ``dynadepth train`` and SIGKILL itself in the middle of its N-th checkpoint write.

    python -m tests.reliability.train_kill_worker N -- <dynadepth train arguments>

The N-th ``torch.save`` of :mod:`dynadepth_core.training.checkpoint` serialises the checkpoint,
writes the first half of the bytes into the temp file, flushes, and the process kills itself with
SIGKILL (no Python clean-up runs, exactly like ``kill -9`` or the OOM killer).
"""

from __future__ import annotations

import io
import os
import signal
import sys
from typing import Any

import torch

from dynadepth_core.cli.main import main
from dynadepth_core.training import checkpoint


def _install(n_kill: int) -> None:
    real_save = torch.save
    calls = {"n": 0}

    def save(obj: Any, f: Any, *args: Any, **kwargs: Any) -> None:
        calls["n"] += 1
        if calls["n"] < n_kill:
            real_save(obj, f, *args, **kwargs)
            return
        buf = io.BytesIO()
        real_save(obj, buf)
        data = buf.getvalue()
        f.write(data[: len(data) // 2])
        f.flush()
        os.fsync(f.fileno())
        print(f"KILLING during checkpoint write {calls['n']}", flush=True)
        os.kill(os.getpid(), signal.SIGKILL)

    checkpoint.torch.save = save  # type: ignore[assignment]


if __name__ == "__main__":
    n = int(sys.argv[1])
    assert sys.argv[2] == "--"
    _install(n)
    sys.exit(main(["train", *sys.argv[3:]]))
