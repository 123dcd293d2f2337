"""What a ``*2bag`` converter wrote and skipped: the record ``kitti2bag`` and ``euroc2bag`` share."""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class ConverterSummary:
    """Counts of one conversion (each converter adds its own fields and first summary line)."""

    frames: dict[str, int] = field(default_factory=dict)
    imu_samples: int = 0
    imu_rate_hz: float = 0.0
    intervals: int = 0
    rejected_intervals: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    bytes_written: int = 0

    def finish(self, out_dir: Path, started: float) -> None:
        """Record the bag's size on disk and the seconds since ``started`` (``time.monotonic()``)."""
        self.bytes_written = sum(p.stat().st_size for p in Path(out_dir).rglob("*") if p.is_file())
        self.seconds = time.monotonic() - started

    def _format(self, first: str, max_imu_gap_s: float, mb_per_s: bool = False) -> str:
        """``first`` line, the interval and throughput lines, the skip counts (one string)."""
        rate = f"{sum(self.frames.values()) / max(self.seconds, 1e-9):.1f} frames/s"
        if mb_per_s:
            rate += f", {self.bytes_written / 1e6 / max(self.seconds, 1e-9):.1f} MB/s"
        lines = [
            first,
            f"frame intervals: {self.intervals}, rejected for IMU gaps > {max_imu_gap_s * 1e3:.0f} ms: "
            f"{self.rejected_intervals}",
            f"{self.seconds:.1f} s, {self.bytes_written / 1e6:.1f} MB ({rate})",
        ]
        if self.skipped:
            lines.append("skipped: " + ", ".join(f"{k}: {v}" for k, v in sorted(self.skipped.items())))
        return "\n".join(lines)
