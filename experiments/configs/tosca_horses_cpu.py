"""The robustness experiment (the paper's Section 3.6) on this 2-core CPU: TOSCA horses
plus perturbed copies, the paper's map layer (k=30, lambda=1e-3, 4 pairs/step,
Adam 1e-3 -> 1e-4) with the DiffusionNet CPU backbone instead of KPConv.

TOSCA is z-up: the eight horses stand on z ~ 0 (min z in -4..0) with heads up
to z ~ 190-270, x is the left-right axis (width ~68) and y the body's length, so
the augmentation rotates about ``up_axis=2`` (FAUST_r's y-up default would tip the
horses over). ``data_root`` is filled in by experiments/robustness.py with the
generated horse set; ``steps`` is its --steps."""

from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(backbone="diffusionnet", backbone_cfg=(("preset", "cpu"), ("up_axis", 2)), k=30, lam=1e-3),
        data_root="",  # filled in by experiments/robustness.py
        split="train",
        batch_pairs=4,
        steps=1000,
        lr=1e-3,
        lr_end=1e-4,
        n_val_pairs=0,  # the generic validation reads unmasked landmarks; perturbed shapes need masked scoring
    )
