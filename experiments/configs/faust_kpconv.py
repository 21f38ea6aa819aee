"""FAUST_r, supervised, with the paper's backbone: KPConv's CPU preset on xyz (issue 14's preset lever).

``faust_wks.py`` (k = 30, λ = 1e-3, 4 pairs per step, 2,000 steps, Adam 1e-3 -> 1e-4, the up-axis
rotation and scaling augmentation) with only the backbone changed from DiffusionNet on WKS to
KPConv's ``cpu`` preset (a constant and the coordinates as input, as in the paper). A stopped run
resumes from its workdir's latest checkpoint:
  python experiments/train.py --config experiments/configs/faust_kpconv.py \
      --workdir benchmarks/runs/faust_kpconv --val_every 500 --ckpt_every 200

Model selection as in ``faust_wks.py``: trained on ``fit`` (tr_reg_000-069), validated on 8
pairs of ``val`` (tr_reg_070-079); the test split is not read here."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "faust_wks.py"))
    return dataclasses.replace(base, model=dataclasses.replace(base.model, backbone="kpconv",
                                                               backbone_cfg=(("preset", "cpu"),)))
