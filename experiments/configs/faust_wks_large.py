"""FAUST_r, supervised, intrinsic input, with the larger CPU preset (issue 14's preset lever).

``faust_wks.py`` (DiffusionNet on WKS, k = 30, λ = 1e-3, 2,000-step schedule) with only the
backbone preset changed from ``cpu`` (width 48, 3 blocks, 64 eigenpairs) to ``cpu_large``
(width 64, 4 blocks, 128 eigenpairs; about 2-2.5x the cost of a step). A stopped run
resumes from its workdir's latest checkpoint:
  nice -n 19 python experiments/train.py --config experiments/configs/faust_wks_large.py \
      --workdir benchmarks/runs/faust_wks_large --val_every 500 --ckpt_every 200

Model selection as in ``faust_wks.py``: trained on ``fit`` (tr_reg_000-069), validated on 8
pairs of ``val`` (tr_reg_070-079); the test split is not read here."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config(preset: str = "cpu_large") -> TrainConfig:
    """``faust_wks.py`` with the DiffusionNet preset ``preset`` (``faust_wks_large.py:full``: the full one)."""
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "faust_wks.py"))
    cfg = dict(base.model.backbone_cfg)
    cfg["preset"] = preset
    return dataclasses.replace(base, model=dataclasses.replace(base.model, backbone_cfg=tuple(sorted(cfg.items()))))
