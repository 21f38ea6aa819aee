"""FAUST_r without labels, with the mirror-tied second branch (``branches="mirror"``).

The same unsupervised loss, data and schedule as ``faust_unsup.py``, but Feat2 is Feat1
seen on the mirror image of the shape (DiffusionNet's gradient rotations negated; see
:class:`dfmjax.model.ModelConfig`). With two independent branches the symmetric and self
maps start near zero, where the quadratic structure terms are flat, and were not learned
in 1,000 steps (validation symmetric/self 42/43); tying the branches by the mirror makes
the self map orientation-reversing from the first step.

No correspondence file of a training shape is read. Trained on ``fit`` (tr_reg_000-069);
the 8 ``val`` pairs (tr_reg_070-079) are scored with ground truth for model selection only."""

from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(backbone="diffusionnet", backbone_cfg=(("input", "wks"), ("preset", "cpu")), k=30, lam=1e-3,
                          branches="mirror"),
        data_root="../shared/data/FAUST_r",
        split="fit",
        val_split="val",
        loss="unsupervised",
        loss_cfg=(),
        batch_pairs=4,
        steps=1000,
        lr=1e-3,
        lr_end=1e-4,
        n_val_pairs=8,
    )
