"""The paper's setting (Section 3.2): KPConv backbone, k=30, lambda=1e-3, 4 pairs/step,
10,000 steps, Adam 1e-3 -> 1e-4, on FAUST_r's training split. Sized for a GPU."""

from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(backbone="kpconv", backbone_cfg=(("preset", "paper"),), k=30, lam=1e-3),
        data_root="../shared/data/FAUST_r",
        batch_pairs=4,
        steps=10_000,
        lr=1e-3,
        lr_end=1e-4,
    )
