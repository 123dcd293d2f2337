"""Summarise a bag for ``dynadepth inspect``: topics, rates, IMU coverage, what training accepts.

:func:`inspect_bag` returns a JSON-ready dict; :func:`format_report` renders it as text. The
acceptance rules are exactly the dataset's (:func:`~dynadepth_core.data.bag_index.check_intervals`),
so "accepted" here means :class:`~dynadepth_core.data.dataset.BagDataset` would use the triplet.

Damaged bags: rosbags refuses an mcap without its footer (recording killed); then the file is
scanned record by record with the ``mcap`` package's stream reader, which reports how many
messages are intact and the log time where the damage starts.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.data.bag_index import IntervalCheck, check_intervals, median_period_ns, read_streams
from dynadepth_core.data.bag_reader import BagReader, check_bag_paths
from dynadepth_core.data.errors import BagError
from dynadepth_core.data.rig import rig_from_tf
from dynadepth_core.data.schema import DEFAULT_FRAMES, DEFAULT_TOPICS, BagTopics, FrameIds


def _rate_hz(stamps_ns: np.ndarray) -> float | None:
    period = median_period_ns(np.asarray(stamps_ns))
    return None if not np.isfinite(period) else 1e9 / period


def _storage_of(path: Path) -> str:
    if path.is_dir():
        import yaml

        try:
            meta = yaml.safe_load((path / "metadata.yaml").read_text()) or {}
            info = meta.get("rosbag2_bagfile_information", {}) if isinstance(meta, dict) else {}
        except (OSError, UnicodeDecodeError, yaml.YAMLError):  # opening the bag then names the problem
            return "rosbag2 (unreadable metadata.yaml)"
        if not isinstance(info, dict):
            info = {}
        return f"rosbag2 v{info.get('version', '?')} {info.get('storage_identifier', '?')}"
    return {".mcap": "mcap file", ".db3": "sqlite3 file", ".bag": "ROS 1 bag"}.get(path.suffix, path.suffix)


def scan_mcap_damage(path: Path) -> dict[str, Any]:
    """Scan an mcap file record by record; where does it stop being readable?"""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    files = [path] if path.suffix == ".mcap" else sorted(path.glob("*.mcap"))
    if not files:
        return {"scanned": False}
    counts: dict[str, int] = {}
    topics: dict[int, str] = {}
    last_ns = None
    error = "no damage found by the stream scan"
    with files[0].open("rb") as fh:
        offset = 0  # end of the last complete record: where the damage starts
        try:
            for rec in StreamReader(fh, skip_magic=False).records:
                offset = fh.tell()
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    name = topics.get(rec.channel_id, str(rec.channel_id))
                    counts[name] = counts.get(name, 0) + 1
                    last_ns = rec.log_time if last_ns is None else max(last_ns, rec.log_time)
        except Exception as err:  # the stream reader raises its own EndOfFile and struct errors
            error = f"{type(err).__name__} {err}".strip()
        else:
            offset = fh.tell()
    return {"scanned": True, "file": str(files[0]), "intact_messages": counts, "last_good_log_time_ns": last_ns,
            "stopped_at_byte": offset, "file_bytes": files[0].stat().st_size, "error": error}


def _interval_stats(checks: list[IntervalCheck]) -> dict[str, Any]:
    n_inside = np.array([c.n_inside for c in checks]) if checks else np.zeros(0)
    gaps = np.array([c.max_gap_s for c in checks if np.isfinite(c.max_gap_s)])
    kinds: dict[str, int] = {}
    for c in checks:
        if not c.ok:
            kinds[c.kind] = kinds.get(c.kind, 0) + 1
    ok = np.array([c.ok for c in checks], dtype=bool)
    triplets_ok = int(np.sum(ok[:-1] & ok[1:])) if ok.size > 1 else 0
    return {
        "total": len(checks),
        "accepted": int(ok.sum()),
        "samples_inside": {"min": int(n_inside.min()), "median": float(np.median(n_inside)),
                           "max": int(n_inside.max())} if n_inside.size else None,
        "max_gap_s": {"median": float(np.median(gaps)), "max": float(gaps.max())} if gaps.size else None,
        "rejected": kinds,
        "triplets": {"total": max(len(checks) - 1, 0), "accepted": triplets_ok},
    }


def inspect_bag(
    path: str | os.PathLike[str],
    topics: BagTopics = DEFAULT_TOPICS,
    frames: FrameIds = DEFAULT_FRAMES,
    max_imu_gap_s: float = 0.05,
    min_imu_samples: int | None = None,
    time_offset_ns: int = 0,
    default_typestore: str | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """The report of one bag (see the module docstring). Raises :class:`BagError` on unreadable paths."""
    p = check_bag_paths(path)[0]
    report: dict[str, Any] = {"bag": str(p), "storage": _storage_of(p), "problems": []}
    problems: list[str] = report["problems"]
    reader = BagReader(p, default_typestore=default_typestore)
    try:
        reader.open()
    except BagError as err:
        report["damage"] = str(err)
        if p.suffix == ".mcap" or (p.is_dir() and any(p.glob("*.mcap"))):
            report["mcap_scan"] = scan_mcap_damage(p)
        problems.append("the bag cannot be opened (see damage)")
        return report
    with reader:
        start, end = reader.start_end_ns()
        duration_s = max(end - start, 0) * 1e-9
        all_topics = reader.topics()
        report.update(start_ns=start, end_ns=end, duration_s=duration_s,
                      messages=sum(n for _, n in all_topics.values()))
        streams = read_streams(reader, topics, tolerate_damage=True, progress=progress)
    report["damage"] = streams.damage
    if streams.damage:
        problems.append("the bag is damaged part-way: only the messages before the damage were used")
    # header-stamp rates for the sensor streams, bag-time rates for the other topics read
    header_rates = {t: _rate_hz(v) for t, v in streams.bag_times_ns.items()}
    header_rates.update({streams.image_topic: _rate_hz(streams.frame_stamps_ns),
                         topics.imu: _rate_hz(streams.imu_stamps_ns), topics.gt_odom: _rate_hz(streams.odom_stamps_ns)})
    report["topics"] = [
        {"topic": t, "type": ty, "count": n,
         "rate_hz": header_rates.get(t) or ((n - 1) / duration_s if n > 1 and duration_s > 0 else None)}
        for t, (ty, n) in sorted(all_topics.items())
    ]
    f = streams.frame_stamps_ns
    report["camera"] = {"topic": streams.image_topic, "type": streams.image_type, "frames": int(f.size),
                        "rate_hz": _rate_hz(f), "size_hw": list(streams.image_size) if streams.image_size[0] else None,
                        "K": streams.K.tolist() if streams.K is not None else None}
    if streams.K is None:
        problems.append(f"no {topics.camera_info}: training needs K= (intrinsics)")
    s = streams.imu_stamps_ns
    imu: dict[str, Any] = {"topic": topics.imu, "samples": int(s.size), "rate_hz": _rate_hz(s)}
    if s.size > 1:
        gaps = np.diff(s)
        j = int(np.argmax(gaps))
        imu.update(first_ns=int(s[0]), last_ns=int(s[-1]), max_gap_s=float(gaps[j]) * 1e-9, max_gap_from_ns=int(s[j]),
                   gaps_over_threshold=int(np.sum(gaps > max_imu_gap_s * 1e9)))
        if f.size and (s[0] > f[0] + time_offset_ns or s[-1] < f[-1] + time_offset_ns):
            problems.append("the IMU stream does not cover the first/last frame (those intervals are rejected)")
    else:
        problems.append(f"no IMU samples on {topics.imu}: training needs them (set --imu-topic)")
    report["imu"] = imu
    checks = check_intervals(f, s, time_offset_ns, max_imu_gap_s, min_imu_samples) if s.size > 1 else []
    report["intervals"] = _interval_stats(checks)
    report["intervals"]["list"] = [
        {"k": c.k, "t0_ns": c.t0_ns - time_offset_ns, "dt_s": (c.t1_ns - c.t0_ns) * 1e-9, "n_inside": c.n_inside,
         "max_gap_s": c.max_gap_s, "verdict": c.kind, "detail": c.detail} for c in checks
    ]
    if checks and report["intervals"]["triplets"]["accepted"] == 0:
        problems.append("training would accept no triplet from this bag")
    try:
        rig = rig_from_tf(streams.tf, frames)
        report["rig"] = {"ok": True, "source": rig.source, "T_cb": rig.T_cb.tolist()}
    except BagError as err:
        report["rig"] = {"ok": False, "detail": str(err)}
        problems.append(f"no camera-IMU extrinsics from {topics.tf_static}: pass a rig YAML")
    report["ground_truth"] = {
        "depth_frames": int(np.sum(streams.depth_bag_ns >= 0)), "odom_samples": int(streams.odom_stamps_ns.size)}
    return report


def _fmt_rate(r: float | None) -> str:
    return "-" if r is None else f"{r:.2f}"


def format_report(rep: dict[str, Any], show_intervals: bool = False, max_rejections: int = 10) -> str:
    """Human-readable text of :func:`inspect_bag`'s report."""
    lines = [f"bag: {rep['bag']} ({rep['storage']})"]
    if "topics" not in rep:
        lines.append(f"  DAMAGED: {rep.get('damage')}")
        scan = rep.get("mcap_scan") or {}
        if scan.get("scanned"):
            n = sum(scan["intact_messages"].values())
            lines.append(f"  stream scan of {scan['file']}: {n} intact messages "
                         f"{scan['intact_messages']}; damage starts at byte {scan['stopped_at_byte']} of "
                         f"{scan['file_bytes']} (after log time {scan['last_good_log_time_ns']} ns): {scan['error']}")
        return "\n".join(lines)
    lines.append(f"  span: {rep['duration_s']:.3f} s from {rep['start_ns']} ns, {rep['messages']} messages")
    if rep.get("damage"):
        lines.append(f"  DAMAGED: {rep['damage']}")
    width = max(len(t["topic"]) for t in rep["topics"]) if rep["topics"] else 5
    lines.append(f"  {'topic':<{width}}  {'type':<32} {'count':>7} {'rate Hz':>8}")
    for t in rep["topics"]:
        lines.append(f"  {t['topic']:<{width}}  {t['type']:<32} {t['count']:>7} {_fmt_rate(t['rate_hz']):>8}")
    cam, imu, iv = rep["camera"], rep["imu"], rep["intervals"]
    size = "x".join(map(str, cam["size_hw"][::-1])) if cam["size_hw"] else "?"
    lines.append(f"  camera: {cam['frames']} frames on {cam['topic']} at {_fmt_rate(cam['rate_hz'])} Hz, {size} px")
    if imu["samples"] > 1:
        lines.append(f"  imu: {imu['samples']} samples at {_fmt_rate(imu['rate_hz'])} Hz, largest gap "
                     f"{imu['max_gap_s']:.4f} s from {imu['max_gap_from_ns']} ns, {imu['gaps_over_threshold']} gaps "
                     "over the threshold")
    if iv["samples_inside"]:
        si, mg = iv["samples_inside"], iv["max_gap_s"] or {"median": float("nan"), "max": float("nan")}
        lines.append(f"  per frame interval: IMU samples inside min/median/max {si['min']}/{si['median']:g}/{si['max']}"
                     f", largest gap median {mg['median']:.4f} s, max {mg['max']:.4f} s")
    tri = iv["triplets"]
    lines.append(f"  training: {iv['accepted']}/{iv['total']} intervals and {tri['accepted']}/{tri['total']} "
                 "triplets accepted")
    for kind, n in sorted(iv["rejected"].items()):
        lines.append(f"    rejected {n} x {kind}")
    rejected = [x for x in iv["list"] if x["verdict"] != "ok"]
    for x in rejected[:max_rejections]:
        lines.append(f"    interval [{x['k']}, {x['k'] + 1}] at {x['t0_ns']} ns: {x['verdict']} ({x['detail']})")
    if len(rejected) > max_rejections:
        lines.append(f"    ... {len(rejected) - max_rejections} more (use --intervals)")
    if show_intervals:
        lines.append("  k      t0_ns                dt_s    inside  max_gap_s  verdict")
        for x in iv["list"]:
            lines.append(f"  {x['k']:<6} {x['t0_ns']:<20} {x['dt_s']:.4f}  {x['n_inside']:>6}  {x['max_gap_s']:.4f}"
                         f"     {x['verdict']}")
    rig = rep["rig"]
    lines.append("  rig: T_cb from /tf_static" if rig["ok"] else f"  rig: {rig['detail']}")
    gt = rep["ground_truth"]
    lines.append(f"  ground truth: {gt['depth_frames']} depth frames, {gt['odom_samples']} odometry samples")
    for prob in rep["problems"]:
        lines.append(f"  PROBLEM: {prob}")
    return "\n".join(lines)
