"""TOSCA horses, xyz input with full SO(3) rotation augmentation: the horse counterpart of
``faust_xyz_so3.py`` for the generalisation table's horse15 column.

``tosca_horses_wks.py`` (DiffusionNet CPU, the paper's map layer, 600 steps on the 4 clean
training horses of ``runs/horses_clean``) with the input switched from WKS to xyz
coordinates, rotated uniformly at random every step, so that the network must learn
rotation-invariant features from coordinates, as the FAUST_r SO(3) candidate does."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "tosca_horses_wks.py"))
    cfg = dict(base.model.backbone_cfg)
    cfg.pop("input")
    cfg["aug_so3"] = True
    return dataclasses.replace(base, model=dataclasses.replace(base.model, backbone_cfg=tuple(sorted(cfg.items()))))
