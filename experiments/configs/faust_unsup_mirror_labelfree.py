r"""``faust_unsup_mirror`` with no label anywhere, model selection included.

The same network, unsupervised loss, seed and 1,000-step schedule as
``faust_unsup_mirror``, on a copy of FAUST_r whose training and validation shapes have no
ground-truth file at all (``runs/faust_unlabelled``: links, nothing copied), so that the
validation of tr_reg_070-079 is the label-free loss (:func:`dfmjax.evaluation.make_label_free_validation_fn`)
and the step is chosen by it. Made by::

  python experiments/make_subset.py --data_root ../shared/data/FAUST_r --notrain_labels \
      --out runs/faust_unlabelled --train $(python -m dfmjax.splits faust train) \
      --val $(python -m dfmjax.splits faust val) --test $(python -m dfmjax.splits faust test)
  python experiments/train.py --config experiments/configs/faust_unsup_mirror_labelfree.py \
      --workdir benchmarks/runs/faust_unsup_mirror_labelfree --val_every 250 --ckpt_every 250 --keep_checkpoints 4

``faust_unsup_mirror_labelfree.py:3000`` is the same with a 3,000-step schedule (the learning rate
decays over it), validated every 500 steps (``--val_every 500 --ckpt_every 500 --keep_checkpoints 6``).
The test shapes (tr_reg_080-099) keep their labels, read only by ``evaluate.py`` for scoring.
"""

import dataclasses

from dfmjax.configs import faust_unsup_mirror
from dfmjax.train_config import TrainConfig


def get_config(steps: str = "1000") -> TrainConfig:
    return dataclasses.replace(faust_unsup_mirror.get_config(), data_root="runs/faust_unlabelled", n_val_pairs=16,
                               steps=int(steps))
