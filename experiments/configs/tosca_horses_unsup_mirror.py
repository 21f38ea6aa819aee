"""TOSCA horses without labels: the unsupervised loss with the mirror-tied branch.

The data, backbone and schedule of ``tosca_horses_wks.py`` (4 clean training horses
horse0/5/6/7, DiffusionNet CPU on WKS, 600 steps), but ``loss="unsupervised"`` and
``branches="mirror"`` (``faust_unsup_mirror.py``'s recipe): no correspondence file is read.
TOSCA_animals ships no train/test split; ``runs/horses_clean`` is the carve-out of
``experiments/make_subset.py`` (see ``tosca_horses_wks.py``), whose test horses include the
rearing horse15."""

from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(backbone="diffusionnet", backbone_cfg=(("input", "wks"), ("preset", "cpu"), ("up_axis", 2)),
                          k=30, lam=1e-3, branches="mirror"),
        data_root="runs/horses_clean",
        split="train",
        loss="unsupervised",
        loss_cfg=(),
        batch_pairs=4,
        steps=600,
        lr=1e-3,
        lr_end=1e-4,
        n_val_pairs=0,
    )
