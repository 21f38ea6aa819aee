"""TOSCA_animals with labels: the supervised counterpart of ``tosca_animals_unsup_mirror.py``.

The same split (the lower-numbered half of each species trains), schedule (800 steps),
within-species pairs (``pair_groups="class"``) and network (DiffusionNet CPU on WKS,
``tosca_horses_wks.py``), with the paper's supervised spectral loss. Its root must hold the
training shapes' ground truth, so it is carved like ``runs/tosca_animals_split`` without
``--notrain_labels``, into ``runs/tosca_animals_split_labelled``."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "tosca_horses_wks.py"))
    return dataclasses.replace(base, data_root="runs/tosca_animals_split_labelled", pair_groups="class", steps=800)
