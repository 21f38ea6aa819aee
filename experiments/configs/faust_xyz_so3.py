"""FAUST_r, xyz input with full SO(3) rotation augmentation (the second candidate of the
generalisation study against ``faust_wks.py``): the same DiffusionNet CPU backbone and
schedule, shapes rotated uniformly at random every step (plus the usual +-10% anisotropic
scaling), so the network must learn rotation-invariant features from coordinates.

Same model-selection protocol: ``fit`` split (tr_reg_000-069), 8 fixed ``val`` pairs
(tr_reg_070-079)."""

from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(backbone="diffusionnet", backbone_cfg=(("aug_so3", True), ("preset", "cpu")), k=30, lam=1e-3),
        data_root="../shared/data/FAUST_r",
        split="fit",
        val_split="val",
        batch_pairs=4,
        steps=2000,
        lr=1e-3,
        lr_end=1e-4,
        n_val_pairs=8,
    )
