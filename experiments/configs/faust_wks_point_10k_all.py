"""The settings chosen on the validation split, retrained on every training shape.

``faust_wks_point_10k.py`` (WKS DiffusionNet CPU, the point loss at weight 3, 10,000 steps)
with ``split="train"``: tr_reg_000-079, the fit and validation shapes together, as issue
14's protocol asks once model selection is done (the final step, 10,000, was the best of
``faust_wks_point_10k``'s checkpoints on validation). Nothing is validated here (the
validation shapes are now training shapes); the test split is read once, by
``experiments/evaluate.py``. About 1 h 50 min on the 2-core CPU; a stopped run resumes
from its workdir (``--workdir benchmarks/runs/faust_wks_point_10k_all --val_every 0
--ckpt_every 200``)."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    here = os.path.dirname(os.path.abspath(__file__))
    chosen = load_config_file(os.path.join(here, "faust_wks_point_10k.py"))
    return dataclasses.replace(chosen, split="train", val_split="", n_val_pairs=0)
