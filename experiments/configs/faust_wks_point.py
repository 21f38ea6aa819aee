"""FAUST_r, supervised, intrinsic input, with the point loss (issue 14's feature lever).

``faust_wks.py`` (DiffusionNet CPU on WKS, k = 30, λ = 1e-3, 2,000 steps) with
:mod:`dfmjax.point_loss` added to the spectral loss: for 256 ground-truth landmarks of each
pair, the cross-entropy of the true vertex among all vertices of the other shape in the
network's own per-vertex features, for the direct, symmetric and self-symmetry maps. The
spectral loss sees the features only through their k = 30 projections; feature-guided ZoomOut
reads them vertex by vertex, which is what this term trains. ``get_config(weight)``: the
term's weight (``faust_wks_point.py:0.3``). A stopped run resumes from its workdir:
  nice -n 19 python experiments/train.py --config experiments/configs/faust_wks_point.py \
      --workdir benchmarks/runs/faust_wks_point --val_every 500 --ckpt_every 200

Model selection as in ``faust_wks.py``: trained on ``fit`` (tr_reg_000-069), validated on 8
pairs of ``val`` (tr_reg_070-079); the test split is not read here."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config(weight: str = "1.0") -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "faust_wks.py"))
    return dataclasses.replace(base, point_weight=float(weight))
