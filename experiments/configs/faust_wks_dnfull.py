"""FAUST_r, supervised, intrinsic input, with the published DiffusionNet size (issue 14's preset lever).

``faust_wks.py`` (DiffusionNet on WKS, k = 30, λ = 1e-3, 2,000-step schedule) with only the
backbone preset changed from ``cpu`` (width 48, 3 blocks, 64 eigenpairs, 1-layer MLPs) to
``full``, the published DiffusionNet size for correspondence (width 128, 4 blocks, 128
eigenpairs, 2-layer MLPs; GPU-scale: 0.4 steps/s on the 2-core CPU, 5x a cpu step). A stopped run
resumes from its workdir's latest checkpoint:
  nice -n 19 python experiments/train.py --config experiments/configs/faust_wks_dnfull.py \
      --workdir benchmarks/runs/faust_wks_dnfull --val_every 500 --ckpt_every 200

Model selection as in ``faust_wks.py``: trained on ``fit`` (tr_reg_000-069), validated on 8
pairs of ``val`` (tr_reg_070-079); the test split is not read here."""

import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    return load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "faust_wks_large.py:full"))
