"""The leave-pose-out recipe with deformation augmentation (issue 40's training lever).

``faust_unseen_poses.py`` on a root that adds 4 randomly deformed copies of each of the 49
fitting shapes (:mod:`dfmjax.deform`: a low-frequency eigenfunction displacement and two
local scalings, mean edge strain about 0.11; same vertices, so the same ground truth).
Validation and test shapes are never deformed. The root is made by

  python experiments/make_deformed.py --data_root runs/faust_unseen_poses \\
      --out runs/faust_unseen_poses_deform --copies 4

and the run, resumed by the same command:

  python experiments/train.py --config experiments/configs/faust_unseen_poses_deform.py \\
      --workdir benchmarks/runs/faust_unseen_poses_deform --val_every 500 --ckpt_every 200
"""

import dataclasses
import os

from dfmjax.cli import load_config_file


def get_config():
    here = os.path.dirname(os.path.abspath(__file__))
    base = load_config_file(os.path.join(here, "faust_unseen_poses.py"))
    return dataclasses.replace(base, data_root="runs/faust_unseen_poses_deform")
