"""FAUST_r, supervised, intrinsic input, with the regulariser's weight λ = 1e-2 (issue 14's λ lever).

``faust_wks.py`` (DiffusionNet CPU on WKS, k = 30, λ = 1e-3, 2,000-step schedule) with only
``lam`` changed. Run to step 500 of the same schedule and compared with ``faust_wks`` at
step 500 (``benchmarks/results/ablation_faust.md``), for lack of CPU time:
  python experiments/train.py --config experiments/configs/faust_wks_lam1e-2.py \
      --workdir benchmarks/runs/faust_wks_lam1e-2 --stop_at 500 --val_every 250

Model selection as in ``faust_wks.py``: trained on ``fit`` (tr_reg_000-069), validated on 8
pairs of ``val`` (tr_reg_070-079); the test split is not read here."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "faust_wks.py"))
    return dataclasses.replace(base, model=dataclasses.replace(base.model, lam=1e-2))
