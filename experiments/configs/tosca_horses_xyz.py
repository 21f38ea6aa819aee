"""TOSCA horses with xyz input: ``tosca_horses_wks.py`` (4 clean training horses, the paper's
map layer, 600 steps) with the DiffusionNet CPU backbone fed coordinates, z up (the
augmentation rotates about ``up_axis=2`` only).

The horse model of the generalisation table's xyz row came from the robustness experiment
(trained on perturbed copies too; its checkpoint is not committed). This one is trained on
the clean horses only, so that horse15 (which rears on its hind legs) can be scored with and
without the test-time rotation search (``experiments/generalisation.py --align_to``) against a
committed checkpoint:
  python experiments/train.py --config experiments/configs/tosca_horses_xyz.py \\
      --workdir benchmarks/runs/tosca_horses_xyz"""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "tosca_horses_wks.py"))
    return dataclasses.replace(base, model=ModelConfig(
        backbone="diffusionnet", backbone_cfg=(("preset", "cpu"), ("up_axis", 2)), k=30, lam=1e-3))
