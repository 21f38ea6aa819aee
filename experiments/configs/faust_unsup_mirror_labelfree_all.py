r"""``faust_unsup_mirror_labelfree.py:3000`` retrained on all of tr_reg_000-079 (the protocol's last
step; no shape held back, so no validation), on the same unlabelled copy ``runs/faust_unlabelled``
(its making: ``faust_unsup_mirror_labelfree.py``). The schedule, 3,000 steps, is the one the label-free
validation chose on 000-069::

  python experiments/train.py --config experiments/configs/faust_unsup_mirror_labelfree_all.py \
      --workdir benchmarks/runs/faust_unsup_mirror_labelfree_3k_all --val_every 0 --ckpt_every 250
"""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train_config import TrainConfig


def get_config() -> TrainConfig:
    here = os.path.dirname(os.path.abspath(__file__))
    base = load_config_file(os.path.join(here, "faust_unsup_mirror_labelfree.py:3000"))
    return dataclasses.replace(base, split="train", val_split="", n_val_pairs=0)
