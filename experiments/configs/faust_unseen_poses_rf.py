"""FAUST_r leave-pose-out with a larger receptive field (issue 40's receptive-field lever).

``faust_unseen_poses.py`` with one change: the DiffusionNet diffusion times start log-spaced over
``(1e-4, 1.0)`` instead of ``(1e-4, 0.1)`` (shapes at unit area). Training barely moves the times
from their start (the shipped models' learned times stay within a few percent of it), so the
start sets the receptive field: at t = 0.1 heat spreads about 0.6 (a limb at unit area), at
t = 1.0 over the whole body, so that a channel can tell a hand from a foot or the head from where
it lies on the body. Same data, split, schedule (2,000 steps) and selection as the recipe; resume
with the same command:

  python experiments/train.py --config experiments/configs/faust_unseen_poses_rf.py \\
      --workdir benchmarks/runs/faust_unseen_poses_rf --val_every 500 --ckpt_every 200
"""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    here = os.path.dirname(os.path.abspath(__file__))
    base = load_config_file(os.path.join(here, "faust_unseen_poses.py"))
    cfg = dict(base.model.backbone_cfg)
    cfg["t_init"] = (1e-4, 1.0)
    return dataclasses.replace(base, model=dataclasses.replace(base.model, backbone_cfg=tuple(sorted(cfg.items()))))
