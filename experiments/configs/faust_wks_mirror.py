"""FAUST_r, supervised, intrinsic input, with the mirror-tied second branch.

``faust_wks.py`` (DiffusionNet CPU on WKS, the supervised spectral loss on all six maps)
with ``branches="mirror"``: one network, Feat2 = Feat1 on the mirror image of the shape
(:class:`dfmjax.model.ModelConfig`), so the self map is orientation-reversing by
construction and the symmetric map is the direct map's mirror. 1,000 steps (the learning
rate decays over them), half of ``faust_wks.py``'s budget, for lack of CPU time.

Model selection as in ``faust_wks.py``: trained on ``fit`` (tr_reg_000-069), validated on 8
pairs of ``val`` (tr_reg_070-079); the test split is not read here."""

from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(backbone="diffusionnet", backbone_cfg=(("input", "wks"), ("preset", "cpu")), k=30, lam=1e-3,
                          branches="mirror"),
        data_root="../shared/data/FAUST_r",
        split="fit",
        val_split="val",
        batch_pairs=4,
        steps=1000,
        lr=1e-3,
        lr_end=1e-4,
        n_val_pairs=8,
    )
