"""Loss-term ablation of the unsupervised FAUST_r run (``faust_unsup_mirror.py``).

``--config experiments/configs/faust_unsup_ablation.py:<term>`` is ``faust_unsup_mirror.py``
with the weight of one term of :data:`dfmjax.unsupervised.TERMS` set to 0 (``:none`` keeps
them all). Everything else (data, seed, 1,000-step schedule) is unchanged, so a run stopped
with ``--stop_at 250`` is compared with the step-250 validation of the full run
(``benchmarks/runs/faust_unsup_mirror``) at the same learning rate; see
``experiments/unsup_ablation.sh``."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.errors import DfmError
from dfmjax.unsupervised import TERMS, UnsupervisedConfig, loss_items


def get_config(without: str = "none"):
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "faust_unsup_mirror.py"))
    if without == "none":
        return base
    if without not in TERMS:
        raise DfmError(f"unknown loss term {without!r} (one of: none, {', '.join(TERMS)})")
    cfg = dataclasses.replace(UnsupervisedConfig.from_items(base.loss_cfg), **{without: 0.0})
    return dataclasses.replace(base, loss_cfg=loss_items(cfg))
