"""Training throughput of whole ``dynadepth train`` runs: one process against ``torchrun`` data-parallel
ranks on the same CPU, and optionally another tree's code (issue #17; docs/PERFORMANCE.md).

    python -m benchmarks.bench_training_ddp --bag BAG [--config config/train_cpu.yaml] [--precision bf16]
        [--ranks 2] [--old-tree DIR --old-config DIR/config/train_cpu.yaml] [--steps 20 80]

Each case trains twice from scratch (``--steps`` a and b) and the steady-state time per step is
``(wall(b) - wall(a)) / (b - a)`` from the runs' ``run.json`` (start-up, caching and the first steps
cancel). Cases: ``single`` (one process, all cores, the config's batch), ``ddp`` (``--ranks``
processes of one thread each, batch / ranks per process: the same global batch; BatchNorm then
normalises over each rank's share of the batch) and ``old`` (``--old-tree``'s code with its own
config as it is). Prints samples/s and the ratios to the first case. Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]


def _config(src: Path, out: Path, **run_and_optim: object) -> Path:
    cfg = yaml.safe_load(src.read_text())
    for section, key in (("optim", "batch_size"), ("run", "precision"), ("run", "num_threads")):
        if key in run_and_optim and run_and_optim[key] is not None:
            cfg.setdefault(section, {})[key] = run_and_optim[key]
    cfg.setdefault("run", {}).update({"checkpoint_every": 100000, "val_every": 0})
    out.write_text(yaml.safe_dump(cfg))
    return out


def _wall(cmd: list[str], out: Path, env: dict[str, str]) -> float:
    # run from the tree whose code is measured: ``python -m`` puts the working directory first on sys.path
    subprocess.run([*cmd, "--out", str(out)], check=True, env=env, cwd=env["PYTHONPATH"],
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return float(json.loads((out / "run.json").read_text())["wall_time_s"])


def per_step(name: str, base: list[str], steps: tuple[int, int], work: Path, env: dict[str, str]) -> float:
    """Steady-state seconds per step of one case."""
    a, b = (_wall([*base, "--max-steps", str(n)], work / f"{name}_{n}", env) for n in steps)
    return (b - a) / (steps[1] - steps[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", required=True)
    ap.add_argument("--config", default=str(REPO / "config" / "train_cpu.yaml"))
    ap.add_argument("--precision", default="bf16")
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--old-tree", type=Path, default=None)
    ap.add_argument("--old-config", type=Path, default=None)
    ap.add_argument("--steps", type=int, nargs=2, default=(20, 80))
    args = ap.parse_args(argv)
    args.bag = str(Path(args.bag).resolve())
    cfg = yaml.safe_load(Path(args.config).read_text())
    batch = int(cfg.get("optim", {}).get("batch_size", 6))
    if batch % args.ranks:
        raise SystemExit(f"batch {batch} does not split over {args.ranks} ranks: pick --ranks dividing it")
    load = os.getloadavg()[0]
    py = sys.executable
    results: list[tuple[str, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        env = dict(os.environ, PYTHONPATH=str(REPO))
        if args.old_tree is not None:
            old_cfg = _config(args.old_config or args.old_tree / "config" / "train_cpu.yaml", work / "old.yaml")
            old_env = dict(os.environ, PYTHONPATH=str(args.old_tree))
            base = [py, "-m", "dynadepth_core.cli.main", "train", "--config", str(old_cfg), "--bag",
                    str(Path(args.bag).resolve()), "--quiet"]
            results.append(("old tree as configured", per_step("old", base, args.steps, work, old_env)))
        single = _config(Path(args.config), work / "single.yaml", precision=args.precision, num_threads=0)
        base = [py, "-m", "dynadepth_core.cli.main", "train", "--config", str(single), "--bag", args.bag, "--quiet"]
        sec = per_step("single", base, args.steps, work, env)
        results.append((f"single process, all cores, {args.precision}", sec))
        ddp = _config(Path(args.config), work / "ddp.yaml", precision=args.precision, num_threads=1,
                      batch_size=batch // args.ranks)
        base = [py, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(args.ranks), "-m",
                "dynadepth_core.cli.main", "train", "--config", str(ddp), "--bag", args.bag, "--quiet"]
        results.append((f"torchrun {args.ranks} ranks x 1 thread, {args.precision}",
                        per_step("ddp", base, args.steps, work, env)))
    print(f"global batch {batch}, steps {args.steps[0]} -> {args.steps[1]}, load average at start {load:.2f}")
    ref = results[0][1]
    for name, sec in results:
        print(f"{name:45s} {sec:6.3f} s/step {batch / sec:6.2f} samples/s  x{ref / sec:4.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
