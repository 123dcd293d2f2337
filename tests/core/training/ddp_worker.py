"""Worker of test_ddp.py, launched by torchrun: 2 steps of DDP training, then every rank saves its parameters.

BatchNorm running statistics are per rank between forwards (DDP broadcasts rank 0's at every forward
and only rank 0 writes checkpoints), so only the parameters are compared.

Usage: ``torchrun --standalone --nproc_per_node 2 ddp_worker.py BAG OUT_DIR``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch

from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.trainer import Trainer, TrainRequest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from conftest import tiny_config_dict


def main() -> None:
    bag, out = sys.argv[1], Path(sys.argv[2])
    cfg = config_from_dict(tiny_config_dict(optim={"max_steps": 2}, run={"checkpoint_every": 2}))
    trainer = Trainer(cfg, TrainRequest(bags=[bag], out_dir=out / "run", device="cpu", quiet=True))
    trainer.run()
    rank = int(os.environ["RANK"])
    torch.save({k: v.detach().clone() for k, v in trainer.model.named_parameters()}, out / f"rank{rank}.pt")


if __name__ == "__main__":
    main()
