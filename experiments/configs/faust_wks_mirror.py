"""FAUST_r, supervised, intrinsic input, with the mirror-tied second branch.

``faust_wks.py`` (DiffusionNet CPU on WKS, the supervised spectral loss on all six maps)
with ``branches="mirror"``: one network, Feat2 = Feat1 on the mirror image of the shape
(:class:`dfmjax.model.ModelConfig`), so the self map is orientation-reversing by
construction and the symmetric map is the direct map's mirror. 1,000 steps (the learning
rate decays over them), half of ``faust_wks.py``'s budget, for lack of CPU time.

Model selection as in ``faust_wks.py``: trained on ``fit`` (tr_reg_000-069), validated on 8
pairs of ``val`` (tr_reg_070-079); the test split is not read here."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    base = load_config_file(os.path.join(os.path.dirname(os.path.abspath(__file__)), "faust_wks.py"))
    return dataclasses.replace(base, model=dataclasses.replace(base.model, branches="mirror"), steps=1000)
