"""TOSCA horses without labels: the unsupervised loss with the mirror-tied branch.

The data, backbone and schedule of ``tosca_horses_wks.py`` (4 clean training horses
horse0/5/6/7, DiffusionNet CPU on WKS, 600 steps), but ``loss="unsupervised"`` and
``branches="mirror"`` (``faust_unsup_mirror.py``'s recipe): no correspondence file is read.
TOSCA_animals ships no train/test split; ``runs/horses_clean`` is the carve-out of
``experiments/make_subset.py`` (see ``tosca_horses_wks.py``), whose test horses include the
rearing horse15."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "tosca_horses_wks.py"))
    return dataclasses.replace(base, model=dataclasses.replace(base.model, branches="mirror"), loss="unsupervised",
                               loss_cfg=())
