"""The configuration of a training run (:class:`TrainConfig`), its JSON form and its checks.

It sits below both :mod:`dfmjax.train` (the loop) and :mod:`dfmjax.checkpoint`
(workdir I/O), so neither has to import the other. ``config.json`` of a workdir is
:meth:`TrainConfig.to_dict`; files written by older versions (without the newer
fields ``val_split``, ``loss``, ``loss_cfg``, ``point_*``, ``pair_groups``) load with those fields' defaults.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Dict, Tuple

from dfmjax.errors import DfmError
from dfmjax.model import ModelConfig

__all__ = ["TrainConfig", "PAIR_GROUPS"]

PAIR_GROUPS = ("", "class")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run. The defaults are the paper's (Section 3.2 / docs/method.md step 6).

    Attributes:
      model: network and functional-map layer.
      data_root: dataset root in the off+vts layout.
      split: which split to draw training pairs from.
      batch_pairs: shape pairs per step (paper: 4), >= 1.
      steps: optimisation steps (paper: 10,000), >= 1.
      lr, lr_end: Adam learning rate, decayed exponentially from lr to lr_end over ``steps`` (> 0).
      seed: the one seed everything random derives from (>= 0).
      augment: random rotation about the up axis + anisotropic scaling.
      n_val_pairs: pairs scored periodically (never the test split), >= 0.
      loss: ``"supervised"`` (the paper's spectral loss against ground-truth maps) or
        ``"unsupervised"`` (:mod:`dfmjax.unsupervised`: reads no correspondence file).
      loss_cfg: ``(name, value)`` options of the unsupervised loss
        (:class:`dfmjax.unsupervised.UnsupervisedConfig` fields: term weights, samples).
      point_weight: weight of :mod:`dfmjax.point_loss` (a supervised landmark-level loss on
        the per-vertex features) added to the spectral loss; 0 (default): the paper's loss.
        Supervised DiffusionNet only.
      point_samples: landmarks drawn per pair for it (>= 1).
      point_temperature: its softmax temperature (> 0).
      pair_groups: which ordered pairs a step draws: ``""`` (default) any two distinct
        shapes of the split; ``"class"`` two shapes of one class, the class being the name
        without its trailing digits (TOSCA's ``cat0``, ``cat10``: ``cat``), for collections
        of several species, where a cat-to-dog map has no meaning. Shapes alone in their
        class are then never drawn.
      val_split: the split those pairs come from: ``""`` = the training split itself (a
        sanity check), ``"val"`` = the held-out validation shapes of
        :meth:`dfmjax.datasets.ShapeDataset.split` (train with ``split="fit"``), the split
        that model selection reads.

    Out-of-range values raise :class:`~dfmjax.errors.DfmError` naming the field.
    """

    model: ModelConfig = ModelConfig()
    data_root: str = "../shared/data/FAUST_r"
    split: str = "train"
    batch_pairs: int = 4
    steps: int = 10_000
    lr: float = 1e-3
    lr_end: float = 1e-4
    seed: int = 0
    augment: bool = True
    n_val_pairs: int = 4
    val_split: str = ""
    loss: str = "supervised"
    loss_cfg: Tuple[Tuple[str, Any], ...] = ()
    point_weight: float = 0.0
    point_samples: int = 256
    point_temperature: float = 0.05
    pair_groups: str = ""

    def __post_init__(self):
        if self.pair_groups not in PAIR_GROUPS:
            raise DfmError(f"bad training config (TrainConfig.pair_groups): {self.pair_groups!r}, expected one "
                           f"of {PAIR_GROUPS}")
        if self.loss not in ("supervised", "unsupervised"):
            raise DfmError(f"unknown loss {self.loss!r}: expected 'supervised' or 'unsupervised'")
        object.__setattr__(self, "loss_cfg", tuple(sorted(tuple(x) for x in self.loss_cfg)))
        for name, lo in (("batch_pairs", 1), ("steps", 1), ("seed", 0), ("n_val_pairs", 0), ("point_samples", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise DfmError(f"bad training config (TrainConfig.{name}): {v!r} must be an integer >= {lo}")
        if not (isinstance(self.point_weight, (int, float)) and 0 <= self.point_weight < float("inf")):
            raise DfmError(f"bad training config (TrainConfig.point_weight): {self.point_weight!r} must be a "
                           "finite number >= 0")
        if self.point_weight and not (self.supervised and self.model.backbone == "diffusionnet"):
            raise DfmError("bad training config (TrainConfig.point_weight): the point loss needs supervised "
                           f"training and per-vertex features (DiffusionNet), got loss={self.loss!r}, "
                           f"backbone={self.model.backbone!r}")
        for name in ("lr", "lr_end", "point_temperature"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not v > 0 or v != v or v == float("inf"):
                raise DfmError(f"bad training config (TrainConfig.{name}): {v!r} must be a finite number > 0")

    @property
    def supervised(self) -> bool:
        return self.loss == "supervised"

    def to_dict(self) -> Dict[str, Any]:
        d = dataclasses.asdict(self)
        d["model"] = json.loads(self.model.to_json())
        return d

    @staticmethod
    def from_dict(d: Dict[str, Any]) -> "TrainConfig":
        d = dict(d)
        d["model"] = ModelConfig.from_json(json.dumps(d["model"]))
        return TrainConfig(**d)

    def identity(self) -> Dict[str, Any]:
        """What must match for a workdir to be resumed (data_root compared by path)."""
        d = self.to_dict()
        d["data_root"] = os.path.abspath(d["data_root"])
        return d
