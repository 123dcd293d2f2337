"""Benchmark: training samples/s of this tree against the 2026-12-13 code (commit 08b8010), same bag, one run.

Usage: ``.venv/bin/python -m benchmarks.bench_training [--bag BAG] [--ref 08b8010] [--steps 3] [--rounds 2]
[--cases old:bf16:1 old:fp32:1 new:fp32:0 new:bf16:0] [--threads 1] [--no-compile] [--interleave 20 [--turn-steps 3]]
[--out out/bench/training.json]``

A case is ``TREE:PRECISION[:THREADS]``: ``old`` is ``git archive REF`` (default 08b8010) unpacked into a temporary
directory, ``new`` this working tree; the precision is the *requested* ``run.precision`` (the new trainer
runs bf16 as fp32 on CPUs without native bf16, see ``training/distributed.amp_precision``), THREADS
the torch intra-op threads of that case (default ``--threads``; ``0`` = torch's default, all cores). Every
case runs ``Trainer.train_step`` of its own tree in its own process (``PYTHONPATH`` = that tree) with
the settings of ``config/train_cpu.yaml`` — cpu preset (ResNet-18 width 0.5, 320x96), batch 6, scale
0, EKF + L_IMU + L_cons, the case's torch threads, channels_last, ``compile_losses`` — on the same bag (``--bag``, or
a 40-frame ``dynadepth synth`` drive made here), v/g from the bag's odometry in both trees. After one
warm-up step (the compile), ``--steps`` steps are timed. The cases alternate round by round (order
reversed every other round), so load changes hit all of them; the reported figure is the best round,
``ratio`` = samples/s / the first case's; ``median`` = the median over rounds of each round's ratio to the first
case in that round (the machine's rate drifts by more than the trees differ, so this is the steadier figure).
The 1-minute load average is recorded around every case.

``--interleave N`` (default 20; 0 = rounds only) then keeps every case's worker process alive at once and runs N turns:
in each, every case in turn runs ``--turn-steps`` steps (the first untimed: it starts on caches another case has just
used), the order reversed every other turn, so each turn's figures are seconds apart; reported: each case's median step
time and the median (and quartiles) over turns of the first case's step time over the case's, with the load around the
turns. On this project's shared 2-core machines that median is the figure to read (docs/PERFORMANCE.md); a round's three
steps can land in a stretch where another tenant takes a core.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
# 08b8010's train_cpu.yaml as configured (bf16, 1 thread), the same in fp32, and this tree's train_cpu.yaml
# (fp32, all cores) and with bf16 requested (runs bf16 only where the CPU has it natively)
DEFAULT_CASES = ["old:bf16:1", "old:fp32:1", "new:fp32:0", "new:bf16:0"]
# v/g from the bag's odometry: the method keys of the newer config first, then those of 08b8010
BATCH = 6  # train_cpu.yaml's batch
METHOD_KEYS = ({"velocity_source": "oracle"}, {"velocity_source": "gt_odom", "gravity_source": "gt_odom"})


def worker_config(precision: str, threads: int, compile_losses: bool, size: tuple[int, int] | None) -> Any:
    """The tree's TrainConfig for train_cpu.yaml's settings (runs inside the worker process)."""
    from dynadepth_core.training.config import config_from_dict
    from dynadepth_core.training.errors import TrainConfigError

    model: dict[str, Any] = {"preset": "cpu", "scales": [0], "pose_trans_gain": 10.0}
    if size is not None:
        model.update(height=size[0], width=size[1])
    last: Exception | None = None
    for method in METHOD_KEYS:
        try:
            return config_from_dict(
                {
                    "model": model,
                    "method": {"use_ekf": True, "imu_photo": True, "consistency": True, "vg": True, **method},
                    "optim": {"batch_size": BATCH, "max_steps": 100_000},
                    "run": {
                        "precision": precision,
                        "channels_last": True,
                        "num_threads": threads,
                        "compile_losses": compile_losses,
                        "val_every": 0,
                        "log_every": 1000,
                        "checkpoint_every": 100_000,
                    },
                }
            )
        except TrainConfigError as err:
            last = err
    raise RuntimeError(f"no method keys this tree accepts: {last}")


def worker(args: argparse.Namespace) -> None:
    """One case in this process: warm-up step, then ``--steps`` timed steps; JSON to ``--worker-out``."""
    import warnings

    import torch

    import dynadepth_core
    from dynadepth_core.training.trainer import Trainer, TrainRequest

    warnings.filterwarnings("ignore")
    tree = Path(args.tree).resolve()
    if Path(dynadepth_core.__file__).resolve().parents[1] != tree:
        raise RuntimeError(f"imported {dynadepth_core.__file__}, not the tree {tree}")
    size = (args.height, args.width) if args.height else None
    cfg = worker_config(args.precision, args.threads, not args.no_compile, size)
    with tempfile.TemporaryDirectory() as tmp:
        req = TrainRequest(bags=[args.bag], out_dir=Path(tmp) / "run", device="cpu", quiet=True)
        trainer = Trainer(cfg, req)
        it = trainer.batches.iterate(0)
        t0 = time.perf_counter()
        trainer.train_step(next(it)[1])
        warmup_s = time.perf_counter() - t0
        if args.serve:  # --interleave: --turn-steps steps per "step" line on stdin, their time as a JSON line
            _serve(trainer, it, warmup_s, getattr(trainer, "precision", cfg.run.precision), args.steps)
            return
        load0 = os.getloadavg()[0]
        losses, times = [], []
        for _ in range(args.steps):
            trainer.step += 1
            batch = next(it)[1]
            t = time.perf_counter()
            _, logs = trainer.train_step(batch)
            times.append(time.perf_counter() - t)
            losses.append(logs.get("loss", float("nan")))
    result = {
        "precision_requested": args.precision,
        "precision_run": getattr(trainer, "precision", cfg.run.precision),
        "sec_per_step": sum(times) / len(times),
        "samples_per_s": cfg.optim.batch_size * len(times) / sum(times),
        "warmup_s": warmup_s,
        "losses": losses,
        "load_1min": [load0, os.getloadavg()[0]],
        "torch_threads": torch.get_num_threads(),
    }
    Path(args.worker_out).write_text(json.dumps(result))


def _serve(trainer: Any, it: Any, warmup_s: float, precision_run: str, steps: int) -> None:
    """Wait for the parent: each ``step`` line runs ``steps`` steps and answers ``@@{json}`` with the mean time of
    all but the first (which runs on caches the other case's turn has just used); ``quit`` ends."""
    import torch

    print("@@" + json.dumps({"ready": True, "warmup_s": warmup_s, "precision_run": precision_run,
                             "torch_threads": torch.get_num_threads()}), flush=True)
    for line in sys.stdin:
        if line.strip() != "step":
            break
        times = []
        for _ in range(steps):
            trainer.step += 1
            batch = next(it)[1]
            t = time.perf_counter()
            trainer.train_step(batch)
            times.append(time.perf_counter() - t)
        timed = times[1:] or times
        print("@@" + json.dumps({"s": sum(timed) / len(timed)}), flush=True)


class _Server:
    """A case's worker process kept alive between steps (``--interleave``)."""

    def __init__(self, case: str, trees: dict[str, Path], args: argparse.Namespace) -> None:
        cmd, tree, env = _worker_command(case, trees, args, args.turn_steps, ["--serve"])
        self.case = case
        self.proc = subprocess.Popen(cmd, cwd=tree, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, bufsize=1)
        self.info = self._read()

    def _read(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith("@@"):
                return dict(json.loads(line[2:]))
        raise RuntimeError(f"case {self.case}: the worker ended (exit {self.proc.wait()})")

    def step(self) -> float:
        assert self.proc.stdin is not None
        self.proc.stdin.write("step\n")
        self.proc.stdin.flush()
        return float(self._read()["s"])

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.write("quit\n")
            self.proc.stdin.close()
        self.proc.wait(timeout=60)


def interleaved(cases: list[str], trees: dict[str, Path], args: argparse.Namespace) -> dict[str, Any]:
    """Every case's worker alive at once (each idle while another steps), ``--turn-steps`` steps each in turn, the
    order reversed every other turn: each turn's cases ran within seconds of each other on the same machine."""
    servers = [_Server(c, trees, args) for c in cases]  # each warms up (compiles) while the others wait
    times: dict[str, list[float]] = {c: [] for c in cases}
    load0 = os.getloadavg()[0]
    try:
        for i in range(args.interleave):
            for srv in servers if i % 2 == 0 else servers[::-1]:
                times[srv.case].append(srv.step())
    finally:
        for srv in servers:
            srv.close()
    first = times[cases[0]]
    out: dict[str, Any] = {}
    for srv in servers:
        t = times[srv.case]
        ratios = [a / b for a, b in zip(first, t, strict=True)]  # samples/s ratio = time ratio, per turn
        out[srv.case] = {"median_step_s": statistics.median(t), "samples_per_s": BATCH / statistics.median(t),
                         "median_turn_ratio": statistics.median(ratios),
                         "turn_ratio_quartiles": [float(q) for q in statistics.quantiles(ratios, n=4)]
                         if len(ratios) >= 2 else [ratios[0]] * 3,
                         "precision_run": srv.info["precision_run"], "torch_threads": srv.info["torch_threads"],
                         "step_s": t, "load_1min": [load0, os.getloadavg()[0]]}
    return out


def make_bag(path: Path, frames: int, size: tuple[int, int]) -> None:
    """A ``dynadepth synth`` drive (seed 1) with this tree."""
    cmd = [sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--out", str(path), "--seed", "1",
           "--frames", str(frames), "--width", str(size[1]), "--height", str(size[0]), "--workers", "1"]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True)


def export_tree(ref: str, dest: Path) -> Path:
    """``git archive REF dynadepth_core`` unpacked into ``dest`` (the working tree is untouched)."""
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "archive", ref, "dynadepth_core"], cwd=ROOT, check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
    return dest


def parse_case(case: str, default_threads: int) -> tuple[str, str, int]:
    """``TREE:PRECISION[:THREADS]`` -> (tree, precision, threads); a clear error otherwise."""
    parts = case.split(":")
    if len(parts) not in (2, 3) or parts[0] not in ("old", "new") or (len(parts) == 3 and not parts[2].isdigit()):
        raise SystemExit(f"--cases: {case!r} is not TREE:PRECISION[:THREADS] with TREE old or new "
                         "(e.g. old:bf16 or new:fp32:2)")
    return parts[0], parts[1], int(parts[2]) if len(parts) == 3 else default_threads


def _worker_command(case: str, trees: dict[str, Path], args: argparse.Namespace, steps: int,
                    extra: list[str]) -> tuple[list[str], Path, dict[str, str]]:
    """The worker process of ``case`` (this script with ``--worker``, the case's tree on ``PYTHONPATH``):
    (command, its working directory, its environment)."""
    tree_name, precision, threads = parse_case(case, args.threads)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", *extra, "--tree", str(trees[tree_name]),
           "--bag", str(args.bag), "--precision", precision, "--steps", str(steps), "--threads", str(threads)]
    if args.no_compile:
        cmd.append("--no-compile")
    if args.height:
        cmd += ["--height", str(args.height), "--width", str(args.width)]
    return cmd, trees[tree_name], {**os.environ, "PYTHONPATH": str(trees[tree_name])}


def run_case(case: str, trees: dict[str, Path], args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    tree_name, precision, threads = parse_case(case, args.threads)
    out = tmp / f"case_{tree_name}_{precision}_{threads}.json"
    cmd, tree, env = _worker_command(case, trees, args, args.steps, ["--worker-out", str(out)])
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"case {case} failed:\n{proc.stderr[-3000:]}")
    return json.loads(out.read_text())


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", type=Path, default=None, help="training bag (default: a 40-frame synth drive)")
    parser.add_argument("--ref", default="08b8010", help="git revision of the old code")
    parser.add_argument("--cases", nargs="+", default=DEFAULT_CASES, help="TREE:PRECISION[:THREADS], TREE old or new")
    parser.add_argument("--steps", type=int, default=3, help="timed steps per case and round")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--no-compile", action="store_true", help="run.compile_losses false (both trees)")
    parser.add_argument("--height", type=int, default=0, help="model input height (0 = the preset's 96)")
    parser.add_argument("--width", type=int, default=0, help="model input width (0 = the preset's 320)")
    parser.add_argument("--out", type=Path, default=Path("out/bench/training.json"))
    parser.add_argument("--interleave", type=int, default=20,
                        help="also N turns with every case's worker alive, --turn-steps steps each per turn (0 = off); "
                             "the steadier figure on a shared machine (docs/PERFORMANCE.md)")
    parser.add_argument("--turn-steps", type=int, default=3,
                        help="steps per case and turn with --interleave; the first of each turn is not timed")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--tree", default=str(ROOT), help=argparse.SUPPRESS)
    parser.add_argument("--precision", default="bf16", help=argparse.SUPPRESS)
    parser.add_argument("--worker-out", default="", help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    if args.worker:
        worker(args)
        return {}
    for case in args.cases:
        parse_case(case, args.threads)
    if args.rounds < 1 or args.steps < 1 or args.interleave < 0 or args.turn_steps < 1:
        raise SystemExit("--rounds, --steps and --turn-steps must be >= 1, --interleave >= 0")
    per_case: dict[str, list[dict[str, Any]]] = {c: [] for c in args.cases}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        trees = {"new": ROOT}
        if any(c.startswith("old:") for c in args.cases):
            trees["old"] = export_tree(args.ref, tmp / "old")
        if args.bag is None:
            args.bag = tmp / "bag"
            make_bag(args.bag, 40, (args.height or 96, args.width or 320))
        for r in range(args.rounds):
            order = args.cases if r % 2 == 0 else list(reversed(args.cases))
            for case in order:
                res = run_case(case, trees, args, tmp)
                per_case[case].append(res)
                print(f"round {r} {case:<12} {res['samples_per_s']:6.2f} samples/s ({res['sec_per_step']:.2f} s/step, "
                      f"ran {res['precision_run']}, load {res['load_1min'][0]:.1f}-{res['load_1min'][1]:.1f})",
                      flush=True)
        inter = interleaved(args.cases, trees, args) if args.interleave > 0 else None
    rows = []
    for case, runs in per_case.items():
        best = max(runs, key=lambda x: x["samples_per_s"])
        rows.append({"variant": case, **best, "rounds_samples_per_s": [x["samples_per_s"] for x in runs]})
    ref = rows[0]["samples_per_s"]
    # each round's ratio to the first case's rate in the same round: the machine's speed drifts by more than the
    # trees differ (docs/PERFORMANCE.md), and a round's cases ran minutes apart at most
    for row in rows:
        row["round_ratios"] = [x / y for x, y in zip(row["rounds_samples_per_s"], rows[0]["rounds_samples_per_s"],
                                                     strict=True)]
        row["median_round_ratio"] = float(statistics.median(row["round_ratios"]))
    print(f"training step (train_cpu.yaml settings: cpu preset, batch 6, scale 0, {args.threads} thread(s) unless "
          "the case names its own), "
          f"old = {args.ref}, best of {args.rounds} rounds x {args.steps} steps")
    print(f"{'case':<12} {'runs':<6} {'thr':>3} {'s/step':>7} {'samples/s':>10} {'ratio':>6} {'median':>6}  "
          "per round (ratio in that round)")
    for row in rows:
        row["ratio"] = row["samples_per_s"] / ref
        rounds = ", ".join(f"{x:.2f} ({q:.2f})" for x, q in zip(row["rounds_samples_per_s"], row["round_ratios"],
                                                                  strict=True))
        print(f"{row['variant']:<12} {row['precision_run']:<6} {row['torch_threads']:>3} {row['sec_per_step']:>7.2f} "
              f"{row['samples_per_s']:>10.2f} "
              f"{row['ratio']:>6.2f} {row['median_round_ratio']:>6.2f}  {rounds}")
    if inter is not None:
        load = next(iter(inter.values()))["load_1min"]
        print(f"interleaved: {args.interleave} turns, every case's worker alive, {args.turn_steps} steps each per "
              f"turn (the first untimed), load {load[0]:.1f}-{load[1]:.1f}")
        print(f"{'case':<12} {'median s/step':>14} {'samples/s':>10} {'median turn ratio':>18}  quartiles")
        for case, r in inter.items():
            q = r["turn_ratio_quartiles"]
            print(f"{case:<12} {r['median_step_s']:>14.3f} {r['samples_per_s']:>10.2f} {r['median_turn_ratio']:>18.2f}"
                  f"  {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f}")
    result = {
        "benchmark": "training",
        "ref": args.ref,
        "bag": str(args.bag),
        "steps": args.steps,
        "rounds": args.rounds,
        "threads": args.threads,
        "compile_losses": not args.no_compile,
        "rows": rows,
        "interleaved": inter,
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "load_average_1min_end": os.getloadavg()[0],
    }
    from dynadepth_core.files import write_json_atomic

    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
