"""``tosca_animals_wks.py`` (supervised, TOSCA_animals' five-species split) with the
mirror-tied second branch (``branches="mirror"``) of ``tosca_animals_unsup_mirror.py``:
the supervised run that differs from the unsupervised one in the loss alone."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "tosca_animals_wks.py"))
    return dataclasses.replace(base, model=dataclasses.replace(base.model, branches="mirror"))
