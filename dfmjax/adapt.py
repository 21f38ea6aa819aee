"""Test-time adaptation: a few hundred steps of the unsupervised loss on the shapes to match.

Starting from any checkpoint (trained with or without labels), the network's weights
are fine-tuned on a test pair or a test collection with the loss of
:mod:`dfmjax.unsupervised` (bijectivity, orthogonality, involution, consistency,
orientation, coupling), which reads no correspondence file: only the meshes. This is
ULRSSM's test-time adaptation (Cao et al., TOG 2023) applied to all six maps.

>>> from dfmjax.adapt import AdaptConfig, adapt_meshes
>>> params = adapt_meshes(cfg.model, params, [mesh_a, mesh_b], AdaptConfig(steps=200))

or, through the matcher, ``Matcher.pretrained().match(a, b, adapt=200)``.

Pairs are drawn at random among the bank's shapes (ordered, distinct), ``batch_pairs``
a step, with the key of step ``s`` derived from ``(seed, s)`` as in training, so an
adaptation is deterministic. A step whose loss or gradient is not finite is refused and
stops the adaptation with :class:`dfmjax.train.TrainingDiverged`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import sys
import time
from typing import Any, Callable, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from dfmjax.batching import ShapeBank, bank_from_meshes
from dfmjax.cache import atomic_write_text
from dfmjax.checkpoint import manager, save_checkpoint, write_config
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh
from dfmjax.model import ModelConfig
from dfmjax.train import (
    TrainingDiverged, commit_state, device_bank, make_bank_step, make_optimizer, pair_groups, step_pairs,
)
from dfmjax.train_config import TrainConfig
from dfmjax.unsupervised import orientation_tensor

__all__ = ["AdaptConfig", "adapt_train_config", "adapt", "adapt_meshes", "save_adapted"]


@dataclasses.dataclass(frozen=True)
class AdaptConfig:
    """A test-time adaptation.

    Attributes:
      steps: optimisation steps (>= 1).
      lr: constant Adam learning rate (> 0).
      batch_pairs: pairs per step (>= 1); a pair of shapes gives the ordered pairs
        (a, b) and (b, a).
      loss_cfg: ``(name, value)`` options of :class:`dfmjax.unsupervised.UnsupervisedConfig`.
      augment: the backbone's training augmentation (off by default: the shapes are
        the ones to be matched, as they are).
      seed: seed of the pair draws and of the coupling term's point samples.
      pair_groups: ``""`` any two of the shapes; ``"class"`` two of one class (the name
        without trailing digits, :attr:`dfmjax.train.TrainConfig.pair_groups`), for a
        collection of several species.
    """

    steps: int = 200
    lr: float = 1e-4
    batch_pairs: int = 1
    loss_cfg: Tuple[Tuple[str, Any], ...] = ()
    augment: bool = False
    seed: int = 0
    pair_groups: str = ""

    def __post_init__(self):
        for name, lo in (("steps", 1), ("batch_pairs", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise DfmError(f"bad adaptation config (AdaptConfig.{name}): {v!r} must be an integer >= {lo}")
        if not (isinstance(self.lr, (int, float)) and np.isfinite(self.lr) and self.lr > 0):
            raise DfmError(f"bad adaptation config (AdaptConfig.lr): {self.lr!r} must be a finite number > 0")
        object.__setattr__(self, "loss_cfg", tuple(sorted(tuple(x) for x in self.loss_cfg)))


def adapt_train_config(model: ModelConfig, acfg: AdaptConfig, data_root: str = "", split: str = "adapt") -> TrainConfig:
    """The :class:`TrainConfig` an adaptation runs as: the unsupervised loss, constant ``lr``."""
    return TrainConfig(model=model, data_root=data_root, split=split, batch_pairs=acfg.batch_pairs,
                       steps=acfg.steps, lr=float(acfg.lr), lr_end=float(acfg.lr), seed=acfg.seed,
                       augment=acfg.augment, n_val_pairs=0, loss="unsupervised", loss_cfg=acfg.loss_cfg,
                       pair_groups=acfg.pair_groups)


@functools.lru_cache(maxsize=8)
def _adapt_step(tcfg: TrainConfig):
    """The optimiser and the jitted step of one adaptation config, built once per config:
    a second adaptation with the same settings (another pair, the matcher's ``adapt=``)
    reuses the compiled step instead of tracing and compiling it again."""
    optimizer = make_optimizer(tcfg)
    return optimizer, make_bank_step(tcfg, optimizer)


def adapt(model: ModelConfig, params, bank: ShapeBank, acfg: AdaptConfig = AdaptConfig(), progress: bool = True,
          log: Optional[Callable[[str], None]] = None, return_state: bool = False):
    """Fine-tune ``params`` on the shapes of ``bank`` with the unsupervised loss.

    Args:
      model: the network's config (the checkpoint's ``cfg.model``).
      params: its parameters (not modified; a new tree is returned).
      bank: the shapes, with ``fm_orient`` (:func:`dfmjax.batching.bank_from_meshes`, or
        :func:`dfmjax.batching.build_bank` with ``with_gt=False, orient_fn=orientation_tensor``).
      acfg: steps, learning rate, pairs per step, loss options.
      progress: a progress bar on stderr.
      return_state: also return the optimiser state (to write an adapted checkpoint).

    Returns:
      ``(params, losses)`` with ``losses (steps,) float32`` the loss of every step
      (``(params, losses, opt_state)`` with ``return_state``).
    """
    from tqdm import tqdm

    if len(bank.names) < 2:
        raise DfmError("test-time adaptation needs at least two shapes (a pair or a collection)")
    if "fm_orient" not in bank.records:
        raise DfmError("test-time adaptation needs the shapes' orientation tensors "
                       "(build the bank with orient_fn=dfmjax.unsupervised.orientation_tensor)")
    tcfg = adapt_train_config(model, acfg)
    optimizer, step_fn = _adapt_step(tcfg)
    params, opt_state = commit_state((params, optimizer.init(params)))  # one compilation, not two
    dbank = device_bank(bank, tcfg)
    base_key = jax.random.PRNGKey(acfg.seed)
    losses = np.zeros(acfg.steps, np.float32)
    n = len(bank.names)
    bar = tqdm(range(1, acfg.steps + 1), desc="adapting", disable=not progress, file=sys.stderr)
    groups = pair_groups(bank.names, tcfg.pair_groups)
    for step in bar:
        idx = jnp.asarray(step_pairs(n, tcfg, step, groups=groups))
        params, opt_state, loss, finite = step_fn(params, opt_state, dbank, idx, jax.random.fold_in(base_key, step))
        if not bool(finite):
            raise TrainingDiverged(f"test-time adaptation diverged (step {step}): a non-finite loss or gradient; "
                                   "that update was not applied (try a smaller lr)")
        losses[step - 1] = float(loss)
        if step % 20 == 0 or step == acfg.steps:
            bar.set_postfix(loss=f"{losses[step - 1]:.4f}")
            if log is not None:
                log(f"adapt step {step}/{acfg.steps}  loss {losses[step - 1]:.4f}")
    return (params, losses, opt_state) if return_state else (params, losses)


def adapt_meshes(model: ModelConfig, params, meshes: Sequence[Mesh], acfg: AdaptConfig = AdaptConfig(),
                 progress: bool = False, use_cache: bool = True, return_losses: bool = False):
    """:func:`adapt` on in-memory meshes (a pair or a collection); returns the adapted params
    (with ``return_losses``: ``(params, (steps,) float32 losses)``)."""
    bank = bank_from_meshes(meshes, model, orient_fn=orientation_tensor, progress=progress, use_cache=use_cache)
    params, losses = adapt(model, params, bank, acfg, progress=progress)
    return (params, losses) if return_losses else params


def save_adapted(workdir: str, model: ModelConfig, params, opt_state, acfg: AdaptConfig, source: str,
                 data_root: str, shapes: Sequence[str], losses: np.ndarray, wall_s: float) -> None:
    """Write an adapted checkpoint: a workdir that :class:`dfmjax.inference.Matcher` and
    ``experiments/evaluate.py`` load like any other, plus ``adapt.json`` (source checkpoint,
    settings, shapes adapted on, loss curve, wall time; no ground truth was read)."""
    write_config(workdir, adapt_train_config(model, acfg, data_root=data_root))
    mngr = manager(workdir)
    save_checkpoint(mngr, acfg.steps, params, opt_state)
    info = {"source_checkpoint": os.path.abspath(source), "data_root": os.path.abspath(data_root) if data_root else "",
            "config": dataclasses.asdict(acfg), "shapes": list(shapes), "used_ground_truth": False,
            "wall_s": round(float(wall_s), 2), "loss_first": float(losses[0]), "loss_last": float(losses[-1]),
            "losses": [round(float(x), 5) for x in losses], "time": time.time()}
    atomic_write_text(os.path.join(workdir, "adapt.json"), json.dumps(info, indent=1))
