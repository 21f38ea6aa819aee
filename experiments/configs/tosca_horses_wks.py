"""TOSCA horses with intrinsic input: the DiffusionNet CPU backbone fed WKS (32 channels),
the paper's map layer (k=30, lambda=1e-3, 4 pairs/step, Adam 1e-3 -> 1e-4), 600 steps (4 shapes, 12 ordered pairs).

Data: the 4 clean training horses of the robustness experiment (horse0/5/6/7), carved
out with
  python experiments/make_subset.py --data_root ../shared/data/TOSCA_animals \
      --train horse0,horse5,horse6,horse7 --test horse10,horse14,horse15,horse17 --out runs/horses_clean
(the test horses include horse15, which rears on its hind legs: the pose the xyz model
of the robustness experiment does not extrapolate to). WKS does not see the pose as long
as the deformation is near-isometric, nor the up axis (``up_axis=2`` only matters for the
augmentation's rotation, which WKS ignores)."""

from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(backbone="diffusionnet", backbone_cfg=(("input", "wks"), ("preset", "cpu"), ("up_axis", 2)),
                          k=30, lam=1e-3),
        data_root="runs/horses_clean",
        split="train",
        batch_pairs=4,
        steps=600,
        lr=1e-3,
        lr_end=1e-4,
        n_val_pairs=0,
    )
