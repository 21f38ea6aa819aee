"""Padding shapes to common sizes (buckets) and stacking them, so that jit sees static shapes.

A bank of shapes is the backbone inputs of every shape, padded to the
element-wise maximum of their sizes (rounded up to a bucket), plus the spectral
entries of :func:`dfmjax.model.shape_record`, stacked along a leading axis.
"""

from __future__ import annotations

import dataclasses
from typing import Dict, List, Sequence

import numpy as np

from dfmjax.model import ModelConfig, shape_record

__all__ = ["bucket", "ShapeBank", "build_bank", "stack_records"]


def bucket(n: int, quantum: int = 256) -> int:
    """Round ``n`` up to a multiple of ``quantum`` (few distinct sizes = few compilations)."""
    return int(-(-int(n) // quantum) * quantum)


def bucket_sizes(sizes_list: Sequence[Dict[str, int]], quantum: int = 256) -> Dict[str, int]:
    """Element-wise max of several shapes' sizes, rounded up to buckets."""
    keys = set().union(*[s.keys() for s in sizes_list])
    return {k: bucket(max(s.get(k, 0) for s in sizes_list), quantum) for k in sorted(keys)}


def stack_records(records: Sequence[Dict[str, np.ndarray]]) -> Dict[str, np.ndarray]:
    """Stack per-shape records (same keys, same shapes) along a new leading axis."""
    return {k: np.stack([r[k] for r in records]) for k in records[0]}


@dataclasses.dataclass(frozen=True, eq=False)
class ShapeBank:
    """Padded, stacked inputs of a list of shapes and their ground-truth landmark bases.

    Attributes:
      names: shape names, in bank order.
      records: ``dict[str, (S, ...) array]`` stacked shape records.
      sizes: the padded sizes.
      lm_evecs / sym_evecs: ``(S, L, k) float32`` eigenvectors at each shape's
        landmarks / mirrored landmarks (for ground-truth maps); absent
        (``None``) when the dataset has no ground truth.
    """

    names: List[str]
    records: Dict[str, np.ndarray]
    sizes: Dict[str, int]
    lm_evecs: np.ndarray = None
    sym_evecs: np.ndarray = None

    def take(self, idx: np.ndarray) -> Dict[str, np.ndarray]:
        return {k: v[idx] for k, v in self.records.items()}


def preprocess_shape(dataset, name: str, cfg: ModelConfig, k_basis: int):
    """One shape's unpadded backbone inputs and its basis (cached pre-processing)."""
    mod = cfg.backbone_module()
    basis = dataset.basis(name, k_basis)
    return mod.preprocess(dataset.mesh(name), basis, cfg.backbone_config()), basis


def basis_size(cfg: ModelConfig, extra: int = 0) -> int:
    """Eigenpairs to compute: the map size, the backbone's own need, and ``extra``."""
    bcfg = cfg.backbone_config()
    return max(cfg.k, int(getattr(bcfg, "k_eig", 0) or 0), extra)


def build_bank(dataset, names: Sequence[str], cfg: ModelConfig, with_gt: bool = True, sizes=None,
               progress: bool = True, k_basis: int = 0) -> ShapeBank:
    """Pre-process, pad and stack shapes (numpy; cached per shape by content)."""
    from tqdm import tqdm
    import sys

    mod = cfg.backbone_module()
    kb = basis_size(cfg, k_basis)
    raw = []
    for n in tqdm(list(names), desc="pre-processing shapes", disable=not progress, file=sys.stderr):
        raw.append(preprocess_shape(dataset, n, cfg, kb))
    if sizes is None:
        sizes = bucket_sizes([mod.sizes(inp) for inp, _ in raw])
    records = []
    for inp, basis in raw:
        records.append(shape_record(mod.pad(inp, sizes), basis.evecs, basis.evals, cfg.k))
    lm = sym = None
    if with_gt:
        lm = np.stack([dataset.basis(n, kb).evecs[dataset.landmarks(n), : cfg.k] for n in names]).astype(np.float32)
        sym = np.stack([dataset.basis(n, kb).evecs[dataset.sym_landmarks(n), : cfg.k] for n in names]).astype(np.float32)
    return ShapeBank(list(names), stack_records(records), dict(sizes), lm, sym)
