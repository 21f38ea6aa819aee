"""The embedded default: a small DiffusionNet on the generated symmetric family (CPU, minutes)."""

from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(
            backbone="diffusionnet",
            backbone_cfg=(("preset", "cpu"), ("width", 32), ("n_blocks", 2), ("out_dim", 64), ("k_eig", 64)),
            k=30,
            lam=1e-3,
        ),
        data_root="",  # filled in by experiments/demo.py with the generated family's root
        batch_pairs=4,
        steps=300,
        lr=1e-3,
        lr_end=1e-4,
        n_val_pairs=2,
    )
