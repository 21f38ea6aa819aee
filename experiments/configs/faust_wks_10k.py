"""FAUST_r, supervised, intrinsic input, on the paper's schedule (issue 14's steps lever).

``faust_wks.py`` (DiffusionNet CPU on WKS, k = 30, λ = 1e-3) with ``steps`` = 10,000, the
paper's, instead of 2,000 (Adam 1e-3 -> 1e-4 over the whole run). About 3 h on the
2-core CPU at ~1.1 s a step; a stopped run resumes from its workdir's latest checkpoint:
  nice -n 19 python experiments/train.py --config experiments/configs/faust_wks_10k.py \
      --workdir benchmarks/runs/faust_wks_10k --val_every 1000 --ckpt_every 200

Model selection as in ``faust_wks.py``: trained on ``fit`` (tr_reg_000-069), validated on 8
pairs of ``val`` (tr_reg_070-079); the test split is not read here."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "faust_wks.py"))
    return dataclasses.replace(base, steps=10000)
