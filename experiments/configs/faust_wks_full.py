"""FAUST_r, intrinsic input, retrained on every training shape (issue 14's protocol, step 2).

``faust_wks.py``'s settings, which were chosen on the validation split (trained on
``fit`` = tr_reg_000-069, validated on tr_reg_070-079), retrained on the whole ``train``
split (tr_reg_000-079) as the paper's protocol trains, with no validation split left to
read. 2,000 steps, Adam 1e-3 -> 1e-4; about 25 min on the 2-core CPU at ~1.5 steps/s:
  python experiments/train.py --config experiments/configs/faust_wks_full.py \
      --workdir benchmarks/runs/faust_wks_full --ckpt_every 200

The test split (080-099) is not read here; it is evaluated once by experiments/evaluate.py."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "faust_wks.py"))
    return dataclasses.replace(base, split="train", val_split="", n_val_pairs=0)
